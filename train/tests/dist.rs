//! Training across processes (`train::dist`) through the binary, on 127.0.0.1 with flex: two
//! ranks end with the parameters of one process over the same micro-batches (`train videogen`
//! and `train recon`), a run of two ranks resumes with two ranks, and in one process with a
//! logged note, to the same end, and a rank killed mid-run ends the other with a clear error instead of a hang.

use burn::backend::Flex;
use burn::module::AutodiffModule;
use burn::prelude::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;

/// A free port on 127.0.0.1 for rank 0.
fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("a free port");
    l.local_addr().expect("address").port()
}

/// `train <kind> --config <base> --set …`, as one process (`rank: None`) or rank r of two.
fn command(kind: &str, base: &Path, sets: &[String], rank: Option<(usize, u16)>, timeout_s: u64) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_train"));
    c.arg(kind).arg("--config").arg(base);
    for s in sets {
        c.arg("--set").arg(s);
    }
    for v in ["WORLD_SIZE", "RANK", "MASTER_ADDR", "MASTER_PORT"] {
        c.env_remove(v);
    }
    if let Some((r, port)) = rank {
        c.env("WORLD_SIZE", "2").env("RANK", r.to_string()).env("MASTER_ADDR", "127.0.0.1");
        c.env("MASTER_PORT", port.to_string()).env("R2E_DIST_TIMEOUT", timeout_s.to_string());
    }
    c
}

fn check(o: &Output, what: &str) {
    assert!(o.status.success(), "{what} failed: {}", String::from_utf8_lossy(&o.stderr));
}

/// Both ranks of a two-process run, to their ends.
fn two_ranks(kind: &str, base: &Path, sets: &[String]) {
    two_ranks_args(kind, base, sets, &[]);
}

/// … with `extra` arguments (`--resume DIR`).
fn two_ranks_args(kind: &str, base: &Path, sets: &[String], extra: &[String]) {
    let port = free_port();
    let spawn = |r| {
        let mut c = command(kind, base, sets, Some((r, port)), 120);
        c.args(extra).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap()
    };
    let (a, b) = (spawn(0), spawn(1));
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    check(&a, "rank 0");
    check(&b, "rank 1");
}

/// Every float parameter of `m`, flattened in visiting order.
fn params(m: &impl Module<Flex>) -> Vec<f32> {
    struct Grab<'a>(&'a mut Vec<f32>);
    impl burn::module::ModuleVisitor<Flex> for Grab<'_> {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<Flex, D>>) {
            self.0.extend(p.val().into_data().convert::<f32>().into_vec::<f32>().unwrap());
        }
    }
    let mut v = vec![];
    m.visit(&mut Grab(&mut v));
    v
}

/// ‖a − b‖ / ‖a‖ over all parameters, after checking that training moved them at all.
fn relative(a: &[f32], b: &[f32], init: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len(), "parameter counts");
    let norm = |v: &mut dyn Iterator<Item = f64>| v.map(|x| x * x).sum::<f64>().sqrt();
    let moved = norm(&mut a.iter().zip(init).map(|(x, y)| (*x - *y) as f64));
    assert!(moved > 0.0, "training did not move the parameters");
    norm(&mut a.iter().zip(b).map(|(x, y)| (*x - *y) as f64)) / norm(&mut a.iter().map(|x| *x as f64))
}

fn videogen_sets(root: &Path, out: &Path, name: &str, steps: u32, ckpt: u32) -> Vec<String> {
    vec![
        format!("data.roots=[\"{}\"]", root.display()),
        "data.sample_size=[24, 32]".into(),
        "data.sample_n_frames=12".into(),
        "data.batch_size=1".into(),
        "data.val_episodes=1".into(),
        format!("run.out_dir=\"{}\"", out.display()),
        format!("run.name=\"{name}\""),
        format!("run.steps={steps}"),
        "run.accum_steps=2".into(),
        "run.eval_every=0".into(),
        format!("run.checkpoint_every={ckpt}"),
        "run.log_every=1".into(),
    ]
}

fn videogen_params(run: &Path, cfg_sets: &[String]) -> Vec<f32> {
    let (cfg, _) = common::config(Path::new("/"), &cfg_sets.iter().map(String::as_str).collect::<Vec<_>>());
    let m = train::videogen::trainer::model_config(&cfg, 3).expect("model config");
    // Through the seeding lock, like every random draw in this binary: the draws are replaced.
    let mut dit = models::nn::init_seeded(&Default::default(), 0, || m.init::<Flex>(&Default::default()));
    models::import::load_burnpack(&mut dit, &run.join("model.bpk")).expect("model.bpk");
    params(&dit)
}

fn videogen_base() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/videogen/synth_tiny.toml")
}

#[test]
fn two_videogen_ranks_end_where_one_process_ends_and_resume_in_one() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::world(tmp.path(), 2);
    let out = tmp.path().join("runs");
    let base = videogen_base();
    let one = videogen_sets(&root, &out, "one", 3, 0);
    check(&command("videogen", &base, &one, None, 0).output().unwrap(), "one process");
    let two = videogen_sets(&root, &out, "two", 3, 1);
    two_ranks("videogen", &base, &two);
    let (cfg, _) = common::config(&root, &[]);
    let init = params(&common::tiny_dit(&cfg).1.valid());
    let a = videogen_params(&out.join("one"), &[]);
    let b = videogen_params(&out.join("two"), &[]);
    let e = relative(&a, &b, &init);
    assert!(e <= 1e-6, "two ranks vs one process: relative difference {e:.3e}");
    // Rank 0 alone wrote the run's files: one metrics line per step (and the final evaluation).
    let m = std::fs::read_to_string(out.join("two/metrics.jsonl")).unwrap();
    let steps = m.lines().filter(|l| l.contains("\"event\":\"step\"")).count();
    assert_eq!(steps, 3, "step lines of the two-rank run: {m}");
    eprintln!("two ranks vs one process: relative difference {e:.3e}");

    // Resume the two-rank run's step-2 checkpoint with two ranks, then in one process (noted):
    // the same end both times.
    let drop_last = || {
        std::fs::remove_dir_all(out.join("two/checkpoints/step_0000003")).unwrap();
        std::fs::remove_file(out.join("two/model.bpk")).unwrap();
    };
    drop_last();
    two_ranks_args("videogen", &base, &two, &["--resume".to_string(), out.join("two").display().to_string()]);
    let e = relative(&a, &videogen_params(&out.join("two"), &[]), &init);
    assert!(e <= 1e-6, "resumed with two ranks: relative difference {e:.3e}");
    drop_last();
    let mut c = command("videogen", &base, &two, None, 0);
    let o = c.arg("--resume").arg(out.join("two")).output().unwrap();
    check(&o, "resume in one process");
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(log.contains("written by a run of 2 process(es), resumed with WORLD_SIZE = 1"), "no note: {log}");
    let e = relative(&a, &videogen_params(&out.join("two"), &[]), &init);
    assert!(e <= 1e-6, "resumed in one process: relative difference {e:.3e}");
    eprintln!("resumed in one process: relative difference {e:.3e}");
}

#[test]
fn two_recon_ranks_end_where_one_process_ends() {
    let tmp = tempfile::tempdir().unwrap();
    common::recon_frames(tmp.path());
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/recon/synth_tiny.toml");
    let (d, out) = (tmp.path().display().to_string(), tmp.path().join("runs"));
    let sets = |name: &str| -> Vec<String> {
        vec![
            format!("data.real=[\"{d}/real\"]"),
            format!("data.sim=[\"{d}/sim\"]"),
            "data.eval_real=[]".into(),
            "data.eval_sim=[]".into(),
            "data.aug.base_width=84".into(),
            "data.samples_per_batch=1".into(),
            "data.workers=1".into(),
            format!("run.out_dir=\"{}\"", out.display()),
            format!("run.name=\"{name}\""),
            "run.steps=2".into(),
            "run.eval_every=0".into(),
            "run.checkpoint_every=0".into(),
            "run.accum_steps=2".into(),
        ]
    };
    check(&command("recon", &base, &sets("one"), None, 0).output().unwrap(), "one process");
    two_ranks("recon", &base, &sets("two"));
    let cfg = models::vggt::VggtConfig::preset("tiny").expect("tiny preset");
    let load = |run: &str| {
        let mut m = models::nn::init_seeded(&Default::default(), 0, || cfg.init::<Flex>(&Default::default()));
        m.load_checkpoint(&out.join(run).join("model.bpk")).expect("model.bpk");
        params(&m)
    };
    let run: train::recon::config::ReconConfig =
        data::config::load(&base, &sets("one")).expect("config").parse().expect("schema");
    let dev = Default::default();
    let init = params(&models::nn::init_seeded(&dev, run.run.seed, || cfg.init::<Flex>(&dev)));
    let e = relative(&load("one"), &load("two"), &init);
    assert!(e <= 1e-6, "two ranks vs one process: relative difference {e:.3e}");
    eprintln!("recon, two ranks vs one process: relative difference {e:.3e}");
}

/// Wait for `c` at most `limit`; kill it and fail when it does not end.
fn wait_for(mut c: Child, limit: Duration) -> Output {
    let t = Instant::now();
    while t.elapsed() < limit {
        if c.try_wait().unwrap().is_some() {
            return c.wait_with_output().unwrap();
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let _ = c.kill();
    panic!("rank 0 still running {} s after its peer was killed: a hang", limit.as_secs());
}

#[test]
fn a_killed_rank_ends_the_other_with_an_error_not_a_hang() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::world(tmp.path(), 2);
    let out = tmp.path().join("runs");
    let sets = videogen_sets(&root, &out, "killed", 500, 0);
    let port = free_port();
    let spawn = |r| {
        let mut c = command("videogen", &videogen_base(), &sets, Some((r, port)), 30);
        c.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap()
    };
    let (a, mut b) = (spawn(0), spawn(1));
    // Both are training once rank 0 has logged two steps.
    let metrics = out.join("killed/metrics.jsonl");
    let t = Instant::now();
    while std::fs::read_to_string(&metrics).map_or(0, |s| s.lines().count()) < 2 {
        assert!(t.elapsed() < Duration::from_secs(300), "the two ranks did not start training");
        std::thread::sleep(Duration::from_millis(100));
    }
    b.kill().unwrap();
    let _ = b.wait();
    let killed_at = Instant::now();
    let o = wait_for(a, Duration::from_secs(90));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "rank 0 succeeded without its peer");
    assert!(err.contains("distributed training: rank 0 of 2"), "rank 0's error does not say what happened: {err}");
    eprintln!(
        "rank 0 stopped {:.1} s after rank 1 was killed: {}",
        killed_at.elapsed().as_secs_f64(),
        err.lines().find(|l| l.contains("distributed training")).unwrap_or("")
    );
}
