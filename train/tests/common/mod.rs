//! What the training tests share: small synthetic worlds (frame folders for `train recon`,
//! episodes for `train videogen`) and the tiny video config over one.
// Each test file uses a different subset.
#![allow(dead_code)]

use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use models::videogen::model::{CosmosMvConfig, CosmosMvDit};
use std::path::{Path, PathBuf};
use train::videogen::config::VideogenConfig;

/// One real-flavour and one sim-flavour 60-frame episode at 128×96 as frame folders
/// `dir/real`, `dir/sim` (every 20th frame).
pub fn recon_frames(dir: &Path) {
    for (flavor, seed, name) in [(data::synth::Flavor::Real, 5, "real"), (data::synth::Flavor::Sim, 6, "sim")] {
        let cfg = data::synth::SynthConfig {
            flavor,
            episodes: 1,
            frames: 60,
            seed,
            width: 128,
            height: 96,
            task_id: 9001,
            with_cup: false,
            param_layout: data::synth::ParamLayout::Beta,
            scene_seed: None,
        };
        let root = dir.join(format!("{name}_raw"));
        data::synth::generate(&root, &cfg, &|_, _| {}).expect("synthetic episode");
        data::synth::export::export_frames(&root, flavor, &dir.join(name), 20).expect("frame folders");
    }
}

/// `episodes` synthetic 60-frame episodes at 96×72 (seed 21) under `dir/world`.
pub fn world(dir: &Path, episodes: usize) -> PathBuf {
    let root = dir.join("world");
    let cfg = data::synth::SynthConfig {
        flavor: data::synth::Flavor::Real,
        episodes,
        frames: 60,
        seed: 21,
        width: 96,
        height: 72,
        task_id: 9001,
        with_cup: false,
        param_layout: data::synth::ParamLayout::Beta,
        scene_seed: None,
    };
    data::synth::generate(&root, &cfg, &|_, _| {}).expect("synthetic episodes");
    root
}

/// `configs/videogen/synth_tiny.toml` over `root` at 24×32, with `extra` overrides.
pub fn config(root: &Path, extra: &[&str]) -> (VideogenConfig, String) {
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/videogen/synth_tiny.toml");
    let mut sets = vec![
        format!("data.roots=[\"{}\"]", root.display()),
        "data.sample_size=[24, 32]".into(),
        "data.sample_n_frames=12".into(),
        "data.batch_size=2".into(),
        "data.val_episodes=1".into(),
        "run.log_every=1".into(),
    ];
    sets.extend(extra.iter().map(|s| s.to_string()));
    let l = data::config::load(&base, &sets).expect("config");
    (l.parse().expect("schema"), l.resolved())
}

/// A freshly initialised (seeded by `run.seed`) DiT of `cfg` (pixel codec: 3 latent channels) on `Autodiff<Flex>`, its
/// configuration and the constant prompt.
pub fn tiny_dit(cfg: &VideogenConfig) -> (CosmosMvConfig, CosmosMvDit<Autodiff<Flex>>, Tensor<Flex, 3>) {
    let dev = Default::default();
    // Seeded as `train videogen` seeds it: the initial weights decide how far a short run gets.
    let m = train::videogen::trainer::model_config(cfg, 3).expect("model config");
    let dit = models::nn::init_seeded(&dev, cfg.run.seed, || m.init::<Autodiff<Flex>>(&dev));
    let (ps, pv) = train::videogen::trainer::prompt(cfg, m.block.text_dim).expect("prompt");
    let prompt = Tensor::<Flex, 1>::from_floats(pv.as_slice(), &dev).reshape([ps[0], ps[1], ps[2]]);
    (m, dit, prompt)
}

/// The stderr of a binary run, for messages.
pub fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// What every `train <loop>` binary run must satisfy, given `train(args)` running it with the
/// run's own `--set` list `sets(steps, extra)`: `--dry-run` prepares the folder only; a run of
/// `steps` writes `files` and logs `steps` step events; a `--resume` with `other` (another
/// config) is refused naming the checkpoint and leaves `config.resolved.toml` as it was; a
/// `--resume` with the same config picks up the last checkpoint.
pub fn check_run_folder(
    run: &Path,
    train: &dyn Fn(&[String]) -> std::process::Output,
    sets: &dyn Fn(u32, &[&str]) -> Vec<String>,
    steps: u32,
    files: &[&str],
    other: &str,
) {
    let resume = || vec!["--resume".to_string(), run.display().to_string()];
    let o = train(&[sets(steps, &[]), vec!["--dry-run".into()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        run.join("config.resolved.toml").is_file() && !run.join("checkpoints").exists(),
        "--dry-run only prepares the folder"
    );
    let o = train(&sets(steps, &[]));
    assert!(o.status.success(), "{}", stderr(&o));
    for f in files {
        assert!(run.join(f).is_file(), "{f} missing after the run");
    }
    let logged = std::fs::read_to_string(run.join("metrics.jsonl"))
        .expect("metrics.jsonl")
        .lines()
        .filter(|l| l.contains("\"event\":\"step\""))
        .count();
    assert_eq!(logged, steps as usize);
    let record = std::fs::read_to_string(run.join("config.resolved.toml")).expect("the run's record");
    let o = train(&[sets(steps, &[other]), resume()].concat());
    assert!(!o.status.success(), "a resume with `{other}` was accepted");
    assert!(stderr(&o).contains("config differs") && stderr(&o).contains("state.json"), "{}", stderr(&o));
    let now = std::fs::read_to_string(run.join("config.resolved.toml")).expect("the run's record");
    assert_eq!(now, record, "a refused resume rewrote the record");
    let o = train(&[sets(steps, &[]), resume()].concat());
    assert!(o.status.success() && stderr(&o).contains("resuming from"), "{}", stderr(&o));
}

type A = Autodiff<Flex>;

/// Every parameter's gradient in `g`, by path (`None` where it has none).
pub fn grads_by_path<M: burn::module::Module<A>>(
    m: &M,
    g: &burn::optim::GradientsParams,
) -> Vec<(String, Option<Vec<f32>>)> {
    struct V<'a>(&'a burn::optim::GradientsParams, Vec<Option<Vec<f32>>>);
    impl burn::module::ModuleVisitor<A> for V<'_> {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<A, D>>) {
            self.1.push(self.0.get::<Flex, D>(p.id).map(|t| t.into_data().into_vec::<f32>().expect("f32")));
        }
    }
    let mut v = V(g, vec![]);
    m.visit(&mut v);
    train::optim::param_paths::<A, _>(m).into_iter().map(|(p, _)| p).zip(v.1).collect()
}

/// Plain and checkpointed gradients (from [`grads_by_path`]) agree: the same parameters have
/// one, at least 90 % do, each within `tol` of the plain one relative to its largest entry.
/// Returns (parameters with a gradient, worst relative difference).
pub fn assert_same_grads(
    plain: &[(String, Option<Vec<f32>>)],
    ckpt: &[(String, Option<Vec<f32>>)],
    tol: f32,
) -> (usize, f32) {
    let with = plain.iter().filter(|(_, g)| g.is_some()).count();
    assert!(with * 10 >= plain.len() * 9, "only {with} of {} parameters have gradients", plain.len());
    let mut worst = 0f32;
    for ((path, x), (_, y)) in plain.iter().zip(ckpt) {
        match (x, y) {
            (None, None) => {}
            (Some(x), Some(y)) => {
                let scale = x.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-20);
                let e = x.iter().zip(y).fold(0f32, |m, (p, q)| m.max((p - q).abs())) / scale;
                assert!(e <= tol, "{path}: relative difference {e:.2e}");
                worst = worst.max(e);
            }
            _ => panic!("{path}: gradient {} plainly, {} checkpointed", x.is_some(), y.is_some()),
        }
    }
    eprintln!("{with} of {} parameters with gradients; worst relative difference {worst:.2e}", plain.len());
    (with, worst)
}
