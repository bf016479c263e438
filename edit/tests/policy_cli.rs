//! The policy loop at a tiny size: synthetic episodes → `infer to-lerobot` (resized to the
//! policy's 64×48) → read back with our LeRobot reader → `train policy` (the library, as the
//! `train` binary runs it) with its loss falling and an exact resume → `infer policy-eval` in the
//! closed-loop simulator: per-layout results, the Wilson interval, a video per recorded layout.

use burn::backend::{Autodiff, Flex};
use data::lerobot::read::Dataset;
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_infer");

fn ok(o: std::process::Output, what: &str) -> String {
    assert!(o.status.success(), "{what} failed: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn config(ds: &Path, out: &Path, steps: usize) -> (train::policy::PolicyTrainConfig, String) {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/policy/synth.toml");
    let sets = [
        format!("data.datasets=[{:?}]", ds.display().to_string()),
        format!("run.out_dir={:?}", out.display().to_string()),
        format!("run.steps={steps}"),
        "run.log_every=5".into(),
        "run.checkpoint_every=10".into(),
        "optim.batch_size=8".into(),
        "model.hidden=64".into(),
    ];
    let l = data::config::load(&p, &sets).unwrap();
    (l.parse().unwrap(), l.resolved())
}

#[test]
fn synthetic_demos_train_a_policy_that_runs_in_closed_loop() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    let o = Command::new(BIN)
        .args(["synth", "--episodes", "3", "--frames", "60", "--width", "96", "--height", "72", "--seed", "4", "--out"])
        .arg(&src)
        .output()
        .unwrap();
    ok(o, "infer synth");
    let ds = tmp.path().join("ds");
    let o = Command::new(BIN)
        .args(["to-lerobot", "--task", "9001", "--size", "64", "48", "--root"])
        .arg(&src)
        .arg("--out")
        .arg(&ds)
        .output()
        .unwrap();
    ok(o, "infer to-lerobot");
    // The dataset holds the episodes' proprio streams, frames at the policy's size.
    let d = Dataset::open(&ds).unwrap();
    assert_eq!(d.episodes.len(), 3);
    let ids = data::agibot::episode_ids(&src, "9001").unwrap();
    let raw = data::agibot::RawEpisode::open(&src, "9001", &ids[0]).unwrap();
    let (s, a) = d.rows(0).unwrap();
    assert_eq!((s.len(), s[0].len(), a[0].len()), (60, 16, 16));
    assert_eq!((s, a), edit::dataset::lerobot::rows(&raw).unwrap(), "state and action as the episode records them");
    let f = d.frames(0, "observation.images.head").unwrap();
    assert_eq!((f.len(), f[0].width, f[0].height), (60, 64, 48));
    // Train 20 steps, interrupted after 10 and resumed: the same weights as 20 in one go.
    let runs = tmp.path().join("runs");
    let dev = Default::default();
    let (cfg, resolved) = config(&ds, &runs, 20);
    let dir = runs.join("policy_synth");
    std::fs::create_dir_all(&dir).unwrap();
    let mut losses = vec![];
    let last =
        train::policy::train::<Autodiff<Flex>>(&cfg, &resolved, &dir, &dev, None, &mut |_, l| losses.push(l)).unwrap();
    assert!(last < losses[0], "L1 {losses:?}");
    let again = tmp.path().join("again");
    std::fs::create_dir_all(&again).unwrap();
    train::policy::train::<Autodiff<Flex>>(&cfg, &resolved, &again, &dev, Some(10), &mut |_, _| {}).unwrap();
    assert!(!again.join("model.bpk").exists() && again.join("checkpoints/step_0000010/state.json").is_file());
    train::policy::train::<Autodiff<Flex>>(&cfg, &resolved, &again, &dev, None, &mut |_, _| {}).unwrap();
    // A resumed run equals the uninterrupted one: the same outputs on the same input.
    let out_of = |d: &Path| -> Vec<f32> {
        use burn::prelude::*;
        let (c, _, m) = models::policy::load_run::<Flex>(d, &dev).unwrap();
        let x =
            Tensor::<Flex, 1>::from_floats(vec![0.5f32; 3 * 3 * 48 * 64].as_slice(), &dev).reshape([1, 3, 3, 48, 64]);
        let st = Tensor::<Flex, 2>::zeros([1, 16], &dev);
        m.forward(&c, x, st).into_data().to_vec().unwrap()
    };
    assert!(out_of(&dir) == out_of(&again), "a resumed run differs from the uninterrupted one");
    // Closed loop on 2 fixed layouts.
    let out = tmp.path().join("eval");
    let o = Command::new(BIN)
        .args(["policy-eval", "--layouts", "2", "--max-steps", "20", "--videos", "1", "--run"])
        .arg(&dir)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = ok(o, "infer policy-eval");
    assert!(stdout.contains("layouts succeeded") && stdout.contains("95 % interval"), "{stdout}");
    let e: serde_json::Value = data::atomic::read_json(&out.join("eval.json")).unwrap();
    assert_eq!(e["results"].as_array().unwrap().len(), 2);
    assert!(e["results"].as_array().unwrap().iter().all(|r| r["steps"].as_u64().unwrap() <= 20));
    let w = e["wilson95"].as_array().unwrap();
    assert!(w[0].as_f64().unwrap() <= e["success_rate"].as_f64().unwrap() && w[1].as_f64().unwrap() > 0.0);
    let v = data::video::probe(&out.join("episode_000.mp4")).unwrap();
    assert_eq!((v.width, v.height), (3 * 64 * 2, 48 * 2));
    assert!(v.frames >= 5 && v.frames <= 20);
}
