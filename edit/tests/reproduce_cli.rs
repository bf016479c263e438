//! `infer reproduce --what policy` at a toy size: every step of the table (scripted demos,
//! their LeRobot subsets, an `infer run` rendering edited demos from their true state, nested
//! subsets of it, `train policy`, `infer policy-eval`) and the Markdown + CSV + PNG it writes;
//! a second invocation finds everything done; a bad row is refused. A `_seed<S>` row trains the
//! same data with another training seed.

use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_infer");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn reproduce(cache: &Path, rows: &str) -> std::process::Output {
    let train = Path::new(BIN).with_file_name(format!("train{}", std::env::consts::EXE_SUFFIX));
    assert!(train.is_file(), "{}: `cargo test --workspace` builds the train binary next to infer", train.display());
    Command::new(BIN)
        .current_dir(Path::new(ROOT).join(".."))
        .args(["reproduce", "--what", "policy", "--cache"])
        .arg(cache)
        .arg("--docs")
        .arg(cache.join("docs"))
        .args(["--rows", rows, "--steps", "8", "--layouts", "2", "--max-steps", "15"])
        .output()
        .unwrap()
}

#[test]
fn the_policy_table_runs_resumes_and_writes_its_outputs() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let o = reproduce(&cache, "scripted_2,render_1x3,render_1x2,render_1x2_seed1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let p = cache.join("policy");
    // The nested subset: render_1x2 holds the first two of the run's three generated demos.
    let run = p.join("gen/render_1x3");
    let recs = edit::dataset::manifest::read_records(&run.join("demos")).unwrap();
    assert_eq!(recs.len(), 3);
    let ds = |n: &str| data::lerobot::read::Dataset::open(&p.join("lerobot").join(n)).unwrap();
    let (two, three) = (ds("render_1x2"), ds("render_1x3"));
    assert_eq!((two.episodes.len(), three.episodes.len(), ds("scripted_2").episodes.len()), (2, 3, 2));
    for k in 0..2 {
        assert_eq!(two.rows(k).unwrap(), three.rows(k).unwrap(), "episode {k} of the nested subsets");
    }
    // Rendered from state: the generated views are the synthetic world's, not noise — the
    // first frame of the first generated demo matches its source's first frame where nothing
    // moved yet (smooth relocation starts from the source layout).
    let f = two.frames(0, "observation.images.head").unwrap();
    let s = ds("scripted_1").frames(0, "observation.images.head").unwrap();
    let mae = f[0].data.iter().zip(&s[0].data).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>()
        / f[0].data.len() as f64;
    assert!(mae < 8.0, "first rendered frame vs the source's: {mae:.1}/255");
    // The outputs: one CSV line per row, in order, and the picture.
    let docs = cache.join("docs");
    let csv = std::fs::read_to_string(docs.join("policy.csv")).unwrap();
    let names: Vec<&str> = csv.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(names, ["scripted_2", "render_1x3", "render_1x2", "render_1x2_seed1"]);
    for l in csv.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        let (k, n): (usize, usize) = (f[5].parse().unwrap(), f[6].parse().unwrap());
        assert!(n == 2 && k <= n, "{l}");
        assert_eq!(f[4], if f[0].ends_with("_seed1") { "1" } else { "0" }, "{l}");
    }
    // The seed repeat: the same data (no LeRobot folder of its own), training seed 1, another
    // policy.
    assert!(!p.join("lerobot/render_1x2_seed1").exists());
    let cfg = |n: &str| std::fs::read_to_string(p.join("runs").join(n).join("config.resolved.toml")).unwrap();
    let (c0, c1) = (cfg("render_1x2"), cfg("render_1x2_seed1"));
    assert!(c0.contains("seed = 0") && c1.contains("seed = 1"), "{c1}");
    assert_eq!(c0.replace("seed = 0", "seed = 1").replace("\"render_1x2\"", "\"render_1x2_seed1\""), c1);
    let bytes = |n: &str| std::fs::read(p.join("runs").join(n).join("model.bpk")).unwrap();
    assert_ne!(bytes("render_1x2"), bytes("render_1x2_seed1"), "another seed trains another policy");
    let md = std::fs::read_to_string(docs.join("policy.md")).unwrap();
    assert!(md.contains("| `render_1x3` | 1 scripted + 3 edited, rendered from state |"), "{md}");
    let png = image::open(docs.join("policy.png")).unwrap();
    assert!(png.width() > 300 && png.height() > 60);
    let eval: serde_json::Value = data::atomic::read_json(&p.join("eval/scripted_2/eval.json")).unwrap();
    assert_eq!(eval["scene_seed"], policy_scene_seed());
    // Everything is cached: a second run does no step again.
    let before = std::fs::read_to_string(p.join("seconds.json")).unwrap();
    let mtime = std::fs::metadata(p.join("runs/scripted_2/model.bpk")).unwrap().modified().unwrap();
    let o = reproduce(&cache, "scripted_2,render_1x3,render_1x2,render_1x2_seed1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read_to_string(p.join("seconds.json")).unwrap(), before);
    assert_eq!(std::fs::metadata(p.join("runs/scripted_2/model.bpk")).unwrap().modified().unwrap(), mtime);
    // A row the study does not know.
    let o = reproduce(&cache, "scripted_2,video_1x2");
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("row `video_1x2`"), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn the_editing_ablations_run_and_write_their_table() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let train = Path::new(BIN).with_file_name(format!("train{}", std::env::consts::EXE_SUFFIX));
    assert!(train.is_file(), "{}: `cargo test --workspace` builds the train binary next to infer", train.display());
    let o = Command::new(BIN)
        .current_dir(Path::new(ROOT).join(".."))
        .args(["reproduce", "--what", "edit", "--cache"])
        .arg(&cache)
        .arg("--docs")
        .arg(cache.join("docs"))
        .args(["--edit-frames", "90", "--edit-size", "128", "96"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(cache.join("docs/edit.csv")).unwrap();
    let rows: Vec<Vec<f64>> =
        csv.lines().skip(1).map(|l| l.split(',').skip(1).map(|x| x.parse().unwrap()).collect()).collect();
    let names: Vec<&str> = csv.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(names.len(), 9);
    let row = |n: &str| &rows[names.iter().position(|x| *x == n).unwrap()];
    // The directions the docs' table shows: the re-rendered arm is exact with pose correction
    // and not without it; without background completion the uncovered pixels are far off;
    // without smooth relocation the first frame jumps.
    assert!(
        row("full")[0] < 1.0 && row("no_pose_correction")[0] > 5.0,
        "arm MAE {:?}",
        (row("full"), row("no_pose_correction"))
    );
    assert!(row("no_background")[4] > 5.0 * row("full")[4], "uncovered MAE");
    assert!(row("no_smooth_relocation")[9] > 3.0 * row("full")[9], "first-frame change");
    assert!(image::open(cache.join("docs/edit.png")).unwrap().height() > 200);
    assert!(std::fs::read_to_string(cache.join("docs/edit.md")).unwrap().contains("(Fig. 7)"));
}

/// The study's workspace, as `configs/infer/policy_synth.toml` names it.
fn policy_scene_seed() -> u64 {
    let t: toml::Value =
        toml::from_str(&std::fs::read_to_string(Path::new(ROOT).join("../configs/infer/policy_synth.toml")).unwrap())
            .unwrap();
    t["source"]["synth"]["scene_seed"].as_integer().unwrap() as u64
}

fn reproduce_what(cache: &Path, what: &str, args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .current_dir(Path::new(ROOT).join(".."))
        .args(["reproduce", "--what", what, "--cache"])
        .arg(cache)
        .arg("--docs")
        .arg(cache.join("docs"))
        .args(args)
        .output()
        .unwrap()
}

/// The CSV's data rows, split.
fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines().skip(1).map(|l| l.split(',').map(String::from).collect()).collect()
}

#[test]
fn the_video_study_and_the_geometry_ablation_run_at_a_toy_size_and_resume() {
    let tmp = tempfile::tempdir().unwrap();
    let cache = tmp.path().join("cache");
    let video = [
        "--video-steps",
        "2",
        "--video-seeds",
        "42",
        "--video-runs",
        "full,no_rays",
        "--video-train-episodes",
        "2",
        "--video-heldout",
        "1",
        "--video-frames",
        "60",
        "--video-max-frames",
        "8",
    ];
    let o = reproduce_what(&cache, "video", &video);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = csv_rows(&cache.join("docs/video.csv"));
    let keys: Vec<(String, String)> = rows.iter().map(|r| (r[0].clone(), r[1].clone())).collect();
    let want = [("full", "truth"), ("full", "noisy"), ("no_rays", "truth"), ("no_rays", "noisy")];
    assert_eq!(keys, want.map(|(a, b)| (a.to_string(), b.to_string())));
    for r in &rows {
        let (psnr, ssim): (f64, f64) = (r[4].parse().unwrap(), r[5].parse().unwrap());
        assert!(psnr.is_finite() && psnr > 5.0 && (0.0..=1.0).contains(&ssim), "{r:?}");
    }
    assert!(image::open(cache.join("docs/video.png")).is_ok());
    let geometry = ["--geometry-steps", "3"];
    let o = reproduce_what(&cache, "geometry", &geometry);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = csv_rows(&cache.join("docs/geometry.csv"));
    assert_eq!(rows.len(), 6);
    let recipes: Vec<&str> = rows.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(recipes, ["hybrid", "sim_only", "real_only", "hybrid", "sim_only", "real_only"]);
    for r in &rows {
        assert!(r[2..].iter().all(|x| x.parse::<f64>().unwrap().is_finite()), "{r:?}");
    }
    let fig = image::open(cache.join("docs/geometry.png")).unwrap();
    assert!(fig.width() > 3 * fig.height(), "truth + three runs side by side");
    // A second pass finds every step done (only the picture is redrawn).
    let secs = |d: &str| std::fs::read_to_string(cache.join(d).join("seconds.json")).unwrap();
    let (v0, g0) = (secs("video_2x60f_gen8"), secs("geometry_60f_3"));
    assert!(reproduce_what(&cache, "video", &video).status.success());
    let o = reproduce_what(&cache, "geometry", &geometry);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(secs("video_2x60f_gen8"), v0);
    let g1: serde_json::Value = serde_json::from_str(&secs("geometry_60f_3")).unwrap();
    let g0: serde_json::Value = serde_json::from_str(&g0).unwrap();
    for (k, v) in g0.as_object().unwrap() {
        if k != "figure" {
            assert_eq!(&g1[k], v, "{k} was run again");
        }
    }
}
