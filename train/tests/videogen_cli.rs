//! `train videogen` through the binary: `--dry-run` prepares the run folder and stops, a short
//! run writes its record, checkpoints, metrics and the exported `model.bpk`, a resume with
//! another config is refused before anything in the folder changes, and a matching resume
//! continues to the end.

use std::path::Path;
use std::process::Command;

mod common;

#[test]
fn train_videogen_binary_runs_resumes_and_refuses_another_config() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::world(tmp.path(), 2);
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/videogen/synth_tiny.toml");
    let out = tmp.path().join("runs");
    let sets = |steps: u32, extra: &[&str]| -> Vec<String> {
        let mut v = vec![
            format!("data.roots=[\"{}\"]", root.display()),
            "data.sample_size=[24, 32]".into(),
            "data.sample_n_frames=12".into(),
            "data.batch_size=1".into(),
            "data.val_episodes=1".into(),
            format!("run.out_dir=\"{}\"", out.display()),
            "run.name=\"cli\"".into(),
            format!("run.steps={steps}"),
            "run.eval_every=0".into(),
            "run.checkpoint_every=2".into(),
            "run.log_every=1".into(),
        ];
        v.extend(extra.iter().map(|s| s.to_string()));
        v.into_iter().flat_map(|s| ["--set".to_string(), s]).collect()
    };
    let train = |args: &[String]| {
        Command::new(env!("CARGO_BIN_EXE_train"))
            .arg("videogen")
            .arg("--config")
            .arg(&base)
            .args(args)
            .output()
            .unwrap()
    };
    let run = out.join("cli");

    let o = train(&[sets(4, &[]), vec!["--dry-run".into()]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        run.join("config.resolved.toml").is_file() && !run.join("checkpoints").exists(),
        "--dry-run only prepares the folder"
    );

    // 4 steps, a checkpoint every 2.
    let o = train(&sets(4, &[]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in [
        "model.bpk",
        "prompt.safetensors",
        "metrics.jsonl",
        "metrics.png",
        "checkpoints/step_0000002/state.json",
        "checkpoints/step_0000004/model.bpk",
    ] {
        assert!(run.join(f).is_file(), "{f} missing after the run");
    }
    let steps = std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .filter(|l| l.contains("\"event\":\"step\""))
        .count();
    assert_eq!(steps, 4);

    // Another config: refused, naming the checkpoint, and the folder's record is untouched.
    let record = std::fs::read_to_string(run.join("config.resolved.toml")).unwrap();
    let o = train(&[sets(4, &["optim.lr=5e-4"]), vec!["--resume".into(), run.display().to_string()]].concat());
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("config differs") && err.contains("state.json"), "{err}");
    assert_eq!(
        std::fs::read_to_string(run.join("config.resolved.toml")).unwrap(),
        record,
        "a refused resume rewrote the record"
    );

    // The same config resumes from the last checkpoint (nothing left to do at step 4).
    let o = train(&[sets(4, &[]), vec!["--resume".into(), run.display().to_string()]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("resuming from"), "{}", String::from_utf8_lossy(&o.stderr));
}
