//! `infer run` end to end on the embedded default (a synthetic source, the shipped video model),
//! at a small size: the generated demos read back as AgiBot-World episodes, the manifest's
//! checksums, the previews and contact sheet, and both LeRobot datasets loaded by their real
//! clients — v3.0 by lerobot 0.4.4, v2.1 by lerobot 0.3.3: every episode, state and action
//! exactly, frames at their timestamps, an action horizon of 50 — and checked by
//! `lerobot-doctor`; resume after `kill -9` at several points, and two shards merged, each equal
//! to the uninterrupted one-process run file for file.

use data::agibot::RawEpisode;
use edit::dataset::manifest::{DemoRecord, verify};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

#[path = "../../tests/support/lerobot.rs"]
mod lerobot;
#[path = "support/records.rs"]
mod records;
use records::{identity, records, tree};

const BIN: &str = env!("CARGO_BIN_EXE_infer");
/// 60 source frames, 2 Euler steps per chunk: the pipeline as shipped, only smaller.
const SMALL: [&str; 4] = ["--set", "source.synth.frames=60", "--set", "videogen.steps=2"];

fn config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/infer/synth_world.toml")
}

fn cmd(out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(BIN);
    c.arg("run").arg("--config").arg(config()).arg("--out").arg(out).args(SMALL).args(extra);
    c
}

fn ok(o: Output, what: &str) -> String {
    assert!(o.status.success(), "{what} failed: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// No half-written demo: every record's files are in place with their checksums, every
/// AgiBot-World episode has a record, nothing staged is left.
fn assert_consistent(out: &Path) {
    let rs = edit::dataset::manifest::read_records(&out.join("demos")).unwrap();
    let agibot = out.join("agibot");
    for r in &rs {
        verify(&agibot, r).unwrap();
    }
    let obs = agibot.join("observations/9001");
    let eps: Vec<String> = if obs.is_dir() {
        std::fs::read_dir(&obs).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect()
    } else {
        vec![]
    };
    for e in &eps {
        assert!(rs.iter().any(|r| &r.episode_id == e), "episode {e} in {} without a record", obs.display());
    }
    assert!(!out.join(".staging").exists(), "{}/.staging left", out.display());
}

const CHECK: &str = r#"
import sys, json
import numpy as np, av
from lerobot.datasets.lerobot_dataset import LeRobotDataset
root, agibot, rows = sys.argv[1], sys.argv[2], json.load(open(sys.argv[3]))
H = 50
ds = LeRobotDataset("local/r2e2r", root=root, video_backend="pyav",
                    delta_timestamps={"action": [t / 30 for t in range(H)]})
out = {"len": len(ds), "episodes": ds.num_episodes, "fps": ds.fps, "state_err": 0.0, "action_err": 0.0,
       "pix_err": 0, "pads": [], "names": ds.meta.features["observation.state"]["names"]}
for e, r in enumerate(rows):
    vids = {}
    for cam in ["head", "hand_left", "hand_right"]:
        c = av.open(f"{agibot}/observations/{r['task']}/{r['episode_id']}/videos/{cam}_color.mp4")
        vids[cam] = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    n = len(r["state"])
    if hasattr(ds, "episode_data_index"):  # v2.1 (lerobot 0.3)
        start = int(ds.episode_data_index["from"][e])
        assert int(ds.episode_data_index["to"][e]) - start == n, (e, n)
    else:  # v3.0
        start = ds.meta.episodes["dataset_from_index"][e]
        assert ds.meta.episodes["length"][e] == n, (e, n)
    for t in sorted({0, 1, n // 2, n - 2, n - 1}):
        it = ds[start + t]
        assert int(it["episode_index"]) == e and int(it["frame_index"]) == t
        out["state_err"] = max(out["state_err"], float(np.abs(it["observation.state"].numpy() - r["state"][t]).max()))
        want = np.array([r["action"][min(t + k, n - 1)] for k in range(H)])
        out["action_err"] = max(out["action_err"], float(np.abs(it["action"].numpy() - want).max()))
        out["pads"].append([int(it["action_is_pad"].sum()), max(0, t + H - n)])
        for cam in ["head", "hand_left", "hand_right"]:
            got = (it[f"observation.images.{cam}"].numpy().transpose(1, 2, 0) * 255).round()
            out["pix_err"] = max(out["pix_err"], float(np.abs(got - vids[cam][t]).mean()))
print(json.dumps(out))
"#;

/// Both LeRobot datasets, each read by its LeRobot against the AgiBot-World demos.
fn check_lerobot(out: &Path, rs: &[DemoRecord]) {
    check_lerobot_version(out, rs, "lerobot_v3", &lerobot::lerobot3_python());
    check_lerobot_version(out, rs, "lerobot_v21", &lerobot::lerobot2_python());
    let info: serde_json::Value = data::atomic::read_json(&out.join("lerobot_v21/meta/info.json")).unwrap();
    assert_eq!((info["codebase_version"].as_str(), info["total_videos"].as_u64()), (Some("v2.1"), Some(6)));
}

/// One dataset read by the real client against the AgiBot-World demos it was built from.
fn check_lerobot_version(out: &Path, rs: &[DemoRecord], name: &str, py: &Path) {
    let agibot = out.join("agibot");
    let rows: Vec<serde_json::Value> = rs
        .iter()
        .map(|r| {
            let ep = RawEpisode::open(&agibot, &r.task, &r.episode_id).unwrap();
            let (s, a) = edit::dataset::lerobot::rows(&ep).unwrap();
            serde_json::json!({"task": r.task, "episode_id": r.episode_id, "state": s, "action": a})
        })
        .collect();
    let rp = out.join("rows.json");
    std::fs::write(&rp, serde_json::to_string(&rows).unwrap()).unwrap();
    let dir = out.join(name);
    let o = lerobot::run_script(py, CHECK, &[dir.to_str().unwrap(), agibot.to_str().unwrap(), rp.to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_str(o.lines().last().unwrap()).unwrap();
    let n: usize = rs.iter().map(|r| r.frames).sum();
    assert_eq!((v["len"].as_u64(), v["episodes"].as_u64(), v["fps"].as_u64()), (Some(n as u64), Some(2), Some(30)));
    assert_eq!(v["names"][0], "left_arm_joint1");
    // f32 in parquet from the f64 streams: exact to f32 rounding.
    assert!(v["state_err"].as_f64().unwrap() < 1e-5 && v["action_err"].as_f64().unwrap() < 1e-5, "{v}");
    // Re-encoded once more (H.264 at 64×48): mean absolute error per pixel, 0–255.
    assert!(v["pix_err"].as_f64().unwrap() <= 6.0, "frames differ from the demos': {v}");
    // Padded exactly past each episode's end: (got, t + 50 − n clamped at 0); t = 0 none, t = n − 1 49.
    let pads: Vec<[u64; 2]> = serde_json::from_value(v["pads"].clone()).unwrap();
    assert!(pads.iter().all(|[g, w]| g == w), "{pads:?}");
    assert_eq!((pads[0], pads[4]), ([0, 0], [49, 49]), "{pads:?}");
    let doc = Command::new(lerobot::lerobot_doctor()).arg("check").arg(&dir).output().unwrap();
    let text = String::from_utf8_lossy(&doc.stdout);
    assert!(doc.status.success() && !text.contains("[FAIL]"), "lerobot-doctor on {name}: {text}");
}

fn check_demos(out: &Path, rs: &[DemoRecord]) {
    let agibot = out.join("agibot");
    for r in rs {
        verify(&agibot, r).unwrap();
        let ep = RawEpisode::open(&agibot, &r.task, &r.episode_id).unwrap();
        assert_eq!(ep.n_frames, r.frames);
        assert_eq!((ep.video[0].width, ep.video[0].height), (64, 48));
        assert!(!ep.task.label_info.action_config.is_empty(), "{}: no segments", r.name);
        let edited = out.join("work/edit").join(&r.source).join(&r.name).join("aligned_joints.h5");
        let want = data::proprio::ProprioStats::read(&edited).unwrap();
        assert_eq!(ep.proprio.joint_position, want.joint_position, "{}: joints differ from the edited demo", r.name);
        assert_eq!(ep.proprio.end_position, want.end_position);
        let dt: Vec<i64> = ep.proprio.timestamp.windows(2).map(|w| w[1] - w[0]).collect();
        assert!(dt.iter().all(|&d| (d - 33_333_333).abs() <= 1), "timestamps not every 1/30 s");
        let pv = data::video::probe(&out.join("previews").join(format!("{}.mp4", r.name))).unwrap();
        assert_eq!((pv.frames, pv.width, pv.height), (r.frames, 3 * 64 * 2, 2 * 48 * 2));
    }
    let sheet = image::open(out.join("contact_sheet.png")).unwrap();
    assert_eq!((sheet.width(), sheet.height()), (6 * 64 * 3, rs.len() as u32 * 48 * 3));
}

/// Start a run, wait until `ready(out)`, kill it (SIGKILL); panics if it ended first.
fn kill_when(out: &Path, what: &str, ready: &dyn Fn(&Path) -> bool) {
    let mut child = cmd(out, &["--resume"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    loop {
        if ready(out) {
            child.kill().unwrap();
            child.wait().unwrap();
            return;
        }
        if let Some(s) = child.try_wait().unwrap() {
            panic!("the run ended ({s}) before `{what}`");
        }
        assert!(t0.elapsed() < Duration::from_secs(600), "`{what}` never happened");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn count(dir: &Path, ext: &str) -> usize {
    std::fs::read_dir(dir).map_or(0, |d| d.flatten().filter(|e| e.path().extension().is_some_and(|x| x == ext)).count())
}

#[test]
fn infer_run_writes_datasets_resumes_after_kill_and_merges_shards() {
    let tmp = tempfile::tempdir().unwrap();
    // 1. One uninterrupted run.
    let one = tmp.path().join("one");
    let stdout = ok(cmd(&one, &[]).output().unwrap(), "infer run");
    assert!(stdout.contains("demos: 2 finished") && stdout.contains("| generate |"), "{stdout}");
    let rs = records(&one);
    assert_eq!(rs.iter().map(|r| r.pair.index).collect::<Vec<_>>(), vec![0, 1]);
    check_demos(&one, &rs);
    check_lerobot(&one, &rs);
    let summary: serde_json::Value = data::atomic::read_json(&one.join("summary.json")).unwrap();
    assert!(summary["rejections"]["checked"].as_u64().unwrap() >= 2, "{summary}");
    // 2. The folder holds a run: refused without --resume, or with another recipe.
    let o = cmd(&one, &[]).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--resume"));
    let o = cmd(&one, &["--resume", "--set", "videogen.seed=2"]).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("config.resolved.toml"));
    let again = ok(cmd(&one, &["--resume"]).output().unwrap(), "resume of a finished run");
    assert!(again.contains("0 made now, 2 kept"), "{again}");
    assert_eq!(identity(&records(&one)), identity(&rs));
    // 3. kill -9 during the source/edit, after the first demo, while the second is generated.
    let k = tmp.path().join("killed");
    let first_src = |o: &Path| o.join("work/edit").is_dir();
    kill_when(&k, "editing starts", &first_src);
    assert_consistent(&k);
    kill_when(&k, "the first demo is finished", &|o| count(&o.join("demos"), "json") == 1);
    assert_consistent(&k);
    let second = |o: &Path| {
        std::fs::read_dir(o.join("work/edit/9001_50001"))
            .map_or(0, |d| d.flatten().filter(|e| e.file_name().to_string_lossy().contains("_trans_")).count())
            == 2
            && count(&o.join("demos"), "json") == 1
    };
    kill_when(&k, "the second demo is being generated", &second);
    assert_consistent(&k);
    ok(cmd(&k, &["--resume"]).output().unwrap(), "resume after kill -9");
    assert_consistent(&k);
    assert_eq!(identity(&records(&k)), identity(&rs), "resumed run differs from the uninterrupted one");
    for d in ["lerobot_v3", "lerobot_v21"] {
        assert_eq!(tree(&k.join(d)), tree(&one.join(d)), "{d}");
    }
    // 4. Two shards and their merge.
    let parts: Vec<PathBuf> = (0..2).map(|i| tmp.path().join(format!("shard{i}"))).collect();
    for (i, p) in parts.iter().enumerate() {
        ok(cmd(p, &["--shard", &format!("{i}/2")]).output().unwrap(), "shard");
        assert_eq!(records(p).iter().map(|r| r.pair.index).collect::<Vec<_>>(), vec![i]);
    }
    let merged = tmp.path().join("merged");
    let mut m = Command::new(BIN);
    m.arg("merge").arg("--out").arg(&merged).arg("--parts").args(&parts);
    ok(m.output().unwrap(), "infer merge");
    assert_eq!(identity(&records(&merged)), identity(&rs), "merged shards differ from the one-process run");
    for d in ["lerobot_v3", "lerobot_v21"] {
        assert_eq!(tree(&merged.join(d)), tree(&one.join(d)), "{d}");
    }
    assert_eq!(tree(&merged.join("agibot")), tree(&one.join("agibot")));
    // A part given twice (or one missing) is refused.
    let mut m = Command::new(BIN);
    m.arg("merge").arg("--out").arg(tmp.path().join("m2")).arg("--parts").arg(&parts[0]).arg(&parts[0]);
    let o = m.output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("every shard exactly once"));
}

fn fails(o: Output, says: &[&str]) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "expected a failure, got success: {}", String::from_utf8_lossy(&o.stdout));
    for s in says {
        assert!(err.contains(s), "the error should name `{s}`: {err}");
    }
    err
}

#[test]
fn infer_run_stops_with_clear_errors_and_keeps_finished_demos() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("src");
    let o = Command::new(BIN)
        .args(["synth", "--episodes", "2", "--frames", "60", "--width", "96", "--height", "72", "--seed", "5", "--out"])
        .arg(&root)
        .output()
        .unwrap();
    ok(o, "infer synth");
    let eps = data::agibot::episode_ids(&root, "9001").unwrap();
    let src = |out: &Path, extra: &[&str]| {
        let mut c = cmd(out, &["--source", root.to_str().unwrap(), "--task", "9001", "--num", "1"]);
        c.args(extra);
        c.output().unwrap()
    };
    // Config mistakes are named before any work: an unknown key, a model trained otherwise.
    fails(src(&tmp.path().join("a"), &["--set", "videogen.stepz=3"]), &["videogen.stepz"]);
    fails(src(&tmp.path().join("b"), &["--set", "videogen.chunk=25"]), &["chunk 4", "videogen.size, chunk"]);
    // Given depth (`depth.mode = "folder"`, float32 metres as depth networks write it) with a NaN.
    let depth = tmp.path().join("depth");
    for cam in data::camera::CAMERAS {
        for i in 0..60 {
            let gt = root.join(format!("ground_truth/9001/{}/depth/{cam}/{i:06}.png", eps[0]));
            let mut d = data::depth::read_depth_png(&gt, data::depth::DepthUnit::TenthMillimetre).unwrap();
            if cam == "head" && i == 3 {
                d.metres[7 * d.width as usize + 5] = f32::NAN;
            }
            let p = depth.join(format!("9001/{}/{cam}/{i:06}.npy", eps[0]));
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            data::npy::write_f32(&p, &[d.height as usize, d.width as usize], &d.metres).unwrap();
        }
    }
    let sets = ["--set", "depth.mode=\"folder\"", "--set"];
    let folder = format!("depth.folder={:?}", depth.display().to_string());
    let args: Vec<&str> = sets.iter().copied().chain([folder.as_str(), "--episodes", &eps[0]]).collect();
    fails(src(&tmp.path().join("nan"), &args), &["head/000003.npy", "not finite at row 7, column 5"]);
    // A truncated video of the second source: the first source's demo is finished and kept.
    let head = root.join(format!("observations/9001/{}/videos/head_color.mp4", eps[1]));
    let bytes = std::fs::read(&head).unwrap();
    std::fs::write(&head, &bytes[..bytes.len() / 3]).unwrap();
    let out = tmp.path().join("trunc");
    fails(src(&out, &[]), &["head_color.mp4", &format!("9001/{}", eps[1])]);
    assert_consistent(&out);
    let rs = edit::dataset::manifest::read_records(&out.join("demos")).unwrap();
    assert_eq!(rs.len(), 1, "the first source's demo is kept");
    // A write that fails (`ulimit -f`: EFBIG, the error path of a full disk) while the second
    // source's demo is edited: named, the finished demo kept; the next resume completes the run.
    std::fs::write(&head, &bytes).unwrap();
    let mut c = Command::new("bash");
    c.args(["-c", "trap '' XFSZ; ulimit -f 1024; exec \"$@\"", "limited", BIN]);
    let full = cmd(&out, &["--resume", "--source", root.to_str().unwrap(), "--task", "9001", "--num", "1"]);
    c.args(full.get_args());
    fails(c.output().unwrap(), &["depthmap.npz", "too large"]);
    assert_consistent(&out);
    assert_eq!(edit::dataset::manifest::read_records(&out.join("demos")).unwrap().len(), 1);
    ok(src(&out, &["--resume"]), "resume after the failed write");
    assert_consistent(&out);
    assert_eq!(records(&out).len(), 2);
    // A missing camera, named.
    std::fs::remove_file(root.join(format!("observations/9001/{}/videos/hand_left_color.mp4", eps[1]))).unwrap();
    fails(src(&tmp.path().join("cam"), &["--episodes", &eps[1]]), &["hand_left_color.mp4"]);
    // No feasible layout: the reasons are counted and the run ends with the fix to make.
    let bad = tmp.path().join("far.toml");
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/edit/synth_world.toml");
    std::fs::write(
        &bad,
        format!(
            "extends = {:?}\n[generation]\ntrans_range.object = [[1.5, 1.5, 0.0], [2.0, 2.0, 0.0]]\n",
            base.display().to_string()
        ),
    )
    .unwrap();
    let set = format!("edit.config={:?}", bad.display().to_string());
    let out = tmp.path().join("far");
    let err = fails(src(&out, &["--episodes", &eps[0], "--set", &set]), &["0 of 1 layouts feasible", "trans_range"]);
    let s: serde_json::Value = data::atomic::read_json(&out.join("summary.json")).unwrap();
    let r = &s["rejections"];
    assert!(r["checked"].as_u64().unwrap() > 0, "{err}: {s}");
    assert_eq!(
        r["checked"],
        r["ik"].as_u64().unwrap()
            + r["overlap"].as_u64().unwrap()
            + r["order"].as_u64().unwrap()
            + s["failed_plans"].as_array().unwrap().len() as u64
    );
}
