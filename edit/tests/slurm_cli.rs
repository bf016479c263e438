//! Generation and training under a real scheduler: a single-node Slurm (Debian's slurm-wlm and
//! munge, brought up in a temporary folder by `scripts/slurm/local_cluster.sh` and stopped
//! afterwards) runs `scripts/slurm/submit_infer.sh` — a 2-task job array of `infer run --shard`
//! on the embedded default plus a merge job that depends on it — and the merged dataset equals
//! a one-process run (the manifest's checksums, the AgiBot-World and LeRobot trees); then
//! `scripts/slurm/train.sbatch` trains `train videogen` with one rank per task (2 tasks).
//! Needs root (the daemons) and `bash scripts/deps.sh --slurm`; without them it fails, naming
//! what is missing.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

#[path = "support/records.rs"]
mod records;
use records::{identity, records, tree};

const INFER: &str = env!("CARGO_BIN_EXE_infer");
/// 60 source frames, 2 Euler steps per chunk (as run_cli.rs).
const SMALL: [&str; 4] = ["--set", "source.synth.frames=60", "--set", "videogen.steps=2"];

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn ok(o: Output, what: &str) -> String {
    assert!(
        o.status.success(),
        "{what} failed: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The cluster of one test; stopped when dropped (also when the test fails).
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
}

impl Cluster {
    fn start(dir: &Path) -> Cluster {
        let script = repo().join("scripts/slurm/local_cluster.sh");
        // Ports of our own, away from a system slurm's 6817/6818.
        let port = 20000 + (std::process::id() % 20000) as u16;
        let o =
            Command::new("bash").arg(&script).arg("start").arg(dir).env("R2E_SLURM_PORT", port.to_string()).output();
        let out = ok(o.expect("bash"), "starting the local Slurm cluster (bash scripts/deps.sh --slurm installs it)");
        assert!(out.contains("SLURM_CONF="), "{out}");
        Cluster { dir: dir.to_path_buf(), conf: dir.join("slurm.conf") }
    }

    fn cmd(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// Wait until job `id` has ended; its final state.
    fn wait(&self, id: &str, limit: Duration) -> String {
        let t = Instant::now();
        loop {
            let o = ok(self.cmd("scontrol").args(["show", "job", id]).output().unwrap(), "scontrol show job");
            let states: Vec<&str> =
                o.split_whitespace().filter_map(|w| w.strip_prefix("JobState=")).collect::<Vec<_>>();
            let done = ["COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "OUT_OF_MEMORY"];
            if !states.is_empty() && states.iter().all(|s| done.contains(s)) {
                return states.join(",");
            }
            assert!(t.elapsed() < limit, "job {id} still not finished after {} s: {o}", limit.as_secs());
            std::thread::sleep(Duration::from_secs(2));
        }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let script = repo().join("scripts/slurm/local_cluster.sh");
        let _ = Command::new("bash").arg(script).arg("stop").arg(&self.dir).output();
    }
}

#[test]
fn a_slurm_job_array_and_its_merge_equal_one_process_and_train_runs_one_rank_per_task() {
    let tmp = tempfile::tempdir().unwrap();
    let cluster = Cluster::start(&tmp.path().join("slurm"));
    let config = repo().join("configs/infer/synth_world.toml");

    // 1. The one-process reference.
    let one = tmp.path().join("one");
    let mut c = Command::new(INFER);
    c.arg("run").arg("--config").arg(&config).arg("--out").arg(&one).args(SMALL);
    ok(c.output().unwrap(), "infer run (one process)");

    // 2. Two array tasks and the merge that depends on them.
    let out = tmp.path().join("sharded");
    let mut c = cluster.cmd("bash");
    c.arg(repo().join("scripts/slurm/submit_infer.sh")).arg("2").arg(&config).arg(&out).args(SMALL);
    let ids = ok(c.env("R2E_INFER", INFER).output().unwrap(), "submit_infer.sh");
    let ids: Vec<&str> = ids.split_whitespace().collect();
    assert_eq!(ids.len(), 2, "submit_infer.sh prints the array's and the merge's job ids: {ids:?}");
    let merge = cluster.wait(ids[1], Duration::from_secs(1200));
    let log = |pattern: &str| {
        std::fs::read_dir(&out)
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(pattern))
            .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default())
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(cluster.wait(ids[0], Duration::from_secs(60)), "COMPLETED,COMPLETED", "{}", log("r2e2r-infer"));
    assert_eq!(merge, "COMPLETED", "the merge job: {}", log("r2e2r-merge"));
    let merged = out.join("merged");
    let rs = records(&one);
    assert_eq!(rs.len(), 2, "the embedded default makes two demos");
    assert_eq!(identity(&records(&merged)), identity(&rs), "merged shards differ from the one-process run");
    for d in ["agibot", "lerobot_v3", "lerobot_v21"] {
        assert_eq!(tree(&merged.join(d)), tree(&one.join(d)), "{d}");
    }

    // 3. Training with one rank per task.
    let world = tmp.path().join("world");
    let synth = data::synth::SynthConfig {
        flavor: data::synth::Flavor::Real,
        episodes: 2,
        frames: 60,
        seed: 21,
        width: 96,
        height: 72,
        task_id: 9001,
        with_cup: false,
        param_layout: data::synth::ParamLayout::Beta,
        scene_seed: None,
    };
    data::synth::generate(&world, &synth, &|_, _| {}).expect("synthetic episodes");
    let runs = tmp.path().join("runs");
    let train = Path::new(INFER).with_file_name("train");
    let mut c = cluster.cmd("sbatch");
    c.args(["--parsable", "--ntasks=2", "--cpus-per-task=1"]).arg(format!("--chdir={}", tmp.path().display()));
    c.arg(repo().join("scripts/slurm/train.sbatch")).arg("videogen").arg("--config");
    c.arg(repo().join("configs/videogen/synth_tiny.toml"));
    for s in [
        format!("data.roots=[\"{}\"]", world.display()),
        "data.sample_size=[24, 32]".into(),
        "data.sample_n_frames=12".into(),
        "data.batch_size=1".into(),
        "data.val_episodes=1".into(),
        format!("run.out_dir=\"{}\"", runs.display()),
        "run.name=\"slurm\"".into(),
        "run.steps=2".into(),
        "run.accum_steps=2".into(),
        "run.eval_every=0".into(),
        "run.log_every=1".into(),
    ] {
        c.arg("--set").arg(s);
    }
    let id = ok(c.env("R2E_TRAIN", &train).env("R2E_DIST_TIMEOUT", "120").output().unwrap(), "sbatch train.sbatch");
    let id = id.trim().split(';').next().unwrap().to_string();
    let state = cluster.wait(&id, Duration::from_secs(600));
    let log = std::fs::read_to_string(tmp.path().join(format!("r2e2r-train_{id}.log"))).unwrap_or_default();
    assert_eq!(state, "COMPLETED", "{log}");
    assert!(log.contains("2 ranks, rank 0 at") && log.contains("rank 1 of 2 joined"), "{log}");
    let run = runs.join("slurm");
    assert!(run.join("model.bpk").is_file(), "rank 0 wrote no model.bpk: {log}");
    let m = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let steps = m.lines().filter(|l| l.contains("\"event\":\"step\"")).count();
    assert_eq!(steps, 2, "one step line per step, from rank 0 alone: {m}");
}
