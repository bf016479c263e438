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

    // 4 steps, a checkpoint every 2.
    let files = [
        "model.bpk",
        "prompt.safetensors",
        "metrics.jsonl",
        "metrics.png",
        "checkpoints/step_0000002/state.json",
        "checkpoints/step_0000004/model.bpk",
    ];
    common::check_run_folder(&run, &train, &sets, 4, &files, "optim.lr=5e-4");
}
