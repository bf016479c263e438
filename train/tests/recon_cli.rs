//! `train recon` through the binary: `--dry-run` prepares the run folder and stops; a short run
//! writes its record, checkpoints, metrics and the final export (`model.safetensors` with the
//! upstream names, `model.bpk`), both of which load back into the tiny model; a resume with
//! another config is refused before the folder's record changes; a matching resume picks up its last checkpoint;
//! a config typo is named with its file and key.

use std::path::Path;
use std::process::Command;

mod common;
use common::{recon_frames as frames, stderr};

#[test]
fn train_recon_binary_runs_exports_resumes_and_refuses_another_config() {
    let tmp = tempfile::tempdir().unwrap();
    frames(tmp.path());
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/recon/synth_tiny.toml");
    let (d, out) = (tmp.path().display().to_string(), tmp.path().join("runs"));
    let sets = |steps: u32, extra: &[&str]| -> Vec<String> {
        let mut v = vec![
            format!("data.real=[\"{d}/real\"]"),
            format!("data.sim=[\"{d}/sim\"]"),
            format!("data.eval_real=[\"{d}/real\"]"),
            "data.eval_sim=[]".into(),
            "data.eval_samples=1".into(),
            "data.aug.base_width=84".into(),
            "data.samples_per_batch=1".into(),
            "data.workers=1".into(),
            format!("run.out_dir=\"{}\"", out.display()),
            "run.name=\"cli\"".into(),
            format!("run.steps={steps}"),
            "run.eval_every=0".into(),
            "run.checkpoint_every=1".into(),
            "run.log_every=1".into(),
            "run.accum_steps=1".into(),
        ];
        v.extend(extra.iter().map(|s| s.to_string()));
        v.into_iter().flat_map(|s| ["--set".to_string(), s]).collect()
    };
    let train = |args: &[String]| {
        Command::new(env!("CARGO_BIN_EXE_train")).arg("recon").arg("--config").arg(&base).args(args).output().unwrap()
    };
    let run = out.join("cli");

    let files = [
        "model.safetensors",
        "model.bpk",
        "metrics.jsonl",
        "metrics.png",
        "checkpoints/step_0000001/state.json",
        "checkpoints/step_0000002/model.bpk",
    ];
    common::check_run_folder(&run, &train, &sets, 2, &files, "optim.lr_heads=5e-4");
    // The export is complete: both files load strictly (every key used, none missing).
    let cfg = models::vggt::VggtConfig::preset("tiny").expect("tiny preset");
    for f in ["model.safetensors", "model.bpk"] {
        let mut m = cfg.init::<burn::backend::Flex>(&Default::default());
        m.load_checkpoint(&run.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    }

    // A typo in a key is named with its origin.
    let o = train(&[sets(2, &["optim.lr_haeds=1e-3"]), vec!["--dry-run".into()]].concat());
    assert!(!o.status.success());
    assert!(stderr(&o).contains("lr_haeds"), "{}", stderr(&o));
}
