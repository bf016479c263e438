//! A LeRobot v3.0 dataset written by `data::lerobot::V3Writer`, loaded by the real client
//! (`LeRobotDataset` of lerobot 0.4.x): every episode and frame count, the tasks, state and
//! action exactly, every camera's frames decoded at their timestamps against what was written,
//! an openpi-style action horizon of 50 (`delta_timestamps`, padding past an episode's end),
//! and the statistics. Bad input is refused with nothing left behind.

use data::lerobot::{Spec, V3Writer};
use data::video::{RgbFrame, VideoCodec};

const CAMS: [&str; 3] = ["head", "hand_left", "hand_right"];
const LENS: [usize; 2] = [60, 45];

fn colour(e: usize, c: usize, t: usize) -> [u8; 3] {
    // Red jumps by 37 levels (mod 200) from frame to frame: a neighbouring frame is far off.
    [(20 + (37 * t) % 200) as u8, (30 + 70 * c) as u8, (60 + 120 * e) as u8]
}

fn frame(e: usize, c: usize, t: usize) -> RgbFrame {
    let mut f = RgbFrame::new(64, 64);
    let [r, g, b] = colour(e, c, t);
    for p in f.data.chunks_exact_mut(3) {
        p.copy_from_slice(&[r, g, b]);
    }
    f
}

fn state(e: usize, t: usize) -> Vec<f32> {
    (0..16).map(|k| (e as f32) * 10.0 + k as f32 * 0.5 + (t as f32 * 0.1).sin()).collect()
}

fn spec() -> Spec {
    Spec {
        fps: 30,
        robot_type: "agibot_g1".into(),
        cameras: CAMS.iter().map(|s| s.to_string()).collect(),
        size: (64, 64),
        state_names: (0..16).map(|k| format!("joint_{k}")).collect(),
        action_names: (0..16).map(|k| format!("target_{k}")).collect(),
        codec: VideoCodec::Av1,
    }
}

/// Write the two episodes; `limits` (data MB, video MB) roll files over.
fn write(root: &std::path::Path, limits: Option<(f64, f64)>) {
    let mut w = V3Writer::create(root, spec()).unwrap();
    if let Some((d, v)) = limits {
        w = w.with_file_limits(d, v);
    }
    for (e, &n) in LENS.iter().enumerate() {
        let s: Vec<Vec<f32>> = (0..n).map(|t| state(e, t)).collect();
        let a: Vec<Vec<f32>> = (0..n).map(|t| state(e, (t + 1).min(n - 1))).collect();
        let task = ["pick the mug", "place the mug"][e];
        w.add_episode(task, &s, &a, &mut |c, t| Ok(frame(e, c, t))).unwrap();
    }
    w.finish().unwrap();
}

const CHECK: &str = r#"
import sys, json
import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
root = sys.argv[1]
ds = LeRobotDataset("local/r2e2r", root=root, video_backend="pyav")
out = {"len": len(ds), "episodes": ds.num_episodes, "fps": ds.fps, "items": []}
for i in range(len(ds)):
    it = ds[i]
    out["items"].append({
        "ep": int(it["episode_index"]), "t": int(it["frame_index"]), "ts": float(it["timestamp"]), "task": it["task"],
        "state": it["observation.state"].tolist(), "action": it["action"].tolist(),
        "rgb": {c: it["observation.images." + c].mean(dim=(1, 2)).tolist() for c in ["head", "hand_left", "hand_right"]},
    })
h = LeRobotDataset("local/r2e2r", root=root, video_backend="pyav", delta_timestamps={"action": [t / ds.fps for t in range(50)]})
for i in [0, 30, 59, 60]:
    it = h[i]
    out.setdefault("horizon", []).append({"i": i, "shape": list(it["action"].shape), "pad": it["action_is_pad"].tolist()})
out["stats_state_mean"] = ds.meta.stats["observation.state"]["mean"].tolist()
print(json.dumps(out))
"#;

#[test]
fn lerobot_loads_what_the_v3_writer_wrote() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    write(&root, None);
    assert!(!tmp.path().join("ds.partial").exists(), "the staging folder is renamed");
    check(&root);
}

/// Files rolled over at every episode (limits far below one episode): each episode in its own
/// data file and video files, its timestamps counted from its file's start.
#[test]
fn lerobot_loads_a_v3_dataset_split_over_files() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    write(&root, Some((1e-6, 1e-6)));
    for f in ["data/chunk-000/file-000.parquet", "data/chunk-000/file-001.parquet"] {
        assert!(root.join(f).is_file(), "{f}");
    }
    for c in CAMS {
        for k in 0..2 {
            let f = root.join(format!("videos/observation.images.{c}/chunk-000/file-{k:03}.mp4"));
            assert_eq!(data::video::probe(&f).unwrap().frames, LENS[k], "{}", f.display());
        }
    }
    check(&root);
}

/// What LeRobot reads back from the two episodes of `write`.
fn check(root: &std::path::Path) {
    let py = r2e2r_tests::lerobot3_python();
    let out = r2e2r_tests::run_script(&py, CHECK, &[root.to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(v["len"], 105);
    assert_eq!(v["episodes"], 2);
    let items = v["items"].as_array().unwrap();
    let mut worst = 0f64;
    for it in items {
        let (e, t) = (it["ep"].as_u64().unwrap() as usize, it["t"].as_u64().unwrap() as usize);
        assert_eq!(it["task"], ["pick the mug", "place the mug"][e]);
        assert!((it["ts"].as_f64().unwrap() - t as f64 / 30.0).abs() < 1e-6);
        let got: Vec<f32> = it["state"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
        assert_eq!(got, state(e, t), "episode {e} frame {t}: observation.state");
        let n = LENS[e];
        let act: Vec<f32> = it["action"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
        assert_eq!(act, state(e, (t + 1).min(n - 1)), "episode {e} frame {t}: action");
        for (c, cam) in CAMS.iter().enumerate() {
            let rgb = it["rgb"][cam].as_array().unwrap();
            for k in 0..3 {
                let d = (rgb[k].as_f64().unwrap() - colour(e, c, t)[k] as f64 / 255.0).abs();
                worst = worst.max(d);
            }
        }
    }
    // AV1 at CRF 30 on flat colours: a few levels of 255; a neighbouring frame would be ≥ 37 off.
    assert!(worst < 8.0 / 255.0, "decoded frames differ from the written ones by up to {:.4}", worst);
    // Horizon 50: frames 0, 30 and 59 of the 60-frame episode (0, 20, 49 steps past its end are
    // padding), frame 0 of the 45-frame one (5 past its end).
    let hz = v["horizon"].as_array().unwrap();
    let pads = |i: usize| hz[i]["pad"].as_array().unwrap().iter().filter(|p| p.as_bool().unwrap()).count();
    assert!(hz.iter().all(|h| h["shape"] == serde_json::json!([50, 16])));
    assert_eq!([pads(0), pads(1), pads(2), pads(3)], [0, 20, 49, 5]);
    let mean: Vec<f64> = v["stats_state_mean"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    let all: Vec<Vec<f32>> = LENS.iter().enumerate().flat_map(|(e, &n)| (0..n).map(move |t| state(e, t))).collect();
    for k in 0..16 {
        let want = all.iter().map(|s| s[k] as f64).sum::<f64>() / all.len() as f64;
        assert!((mean[k] - want).abs() < 1e-9, "stats mean of component {k}");
    }
}

#[test]
fn bad_episodes_are_refused_and_nothing_is_left_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let mut w = V3Writer::create(&root, spec()).unwrap();
    let s = vec![state(0, 0); 3];
    let short = vec![vec![0.0; 15]; 3];
    let e = w.add_episode("x", &s, &short, &mut |c, t| Ok(frame(0, c, t))).unwrap_err().to_string();
    assert!(e.contains("action must hold 16"), "{e}");
    let mut nan = s.clone();
    nan[1][3] = f32::NAN;
    let e = w.add_episode("x", &nan, &s, &mut |c, t| Ok(frame(0, c, t))).unwrap_err().to_string();
    assert!(e.contains("frame 1") && e.contains("finite"), "{e}");
    drop(w);
    assert!(!root.exists() && !tmp.path().join("ds.partial").exists(), "nothing is left behind");
    assert!(V3Writer::create(tmp.path(), spec()).is_err(), "an existing folder is refused");
    let small = Spec { size: (64, 48), ..spec() };
    let e = V3Writer::create(&root, small).err().expect("AV1 below 64×64 is refused").to_string();
    assert!(e.contains("64×48") && e.contains("h264"), "{e}");
}

/// Our reader (`data::lerobot::read`) on what both writers wrote, files rolled over or not:
/// episodes, tasks, state and action exactly, every frame within the codec's error; the bulk
/// reads (`rows_all`, `frames_all`) equal the per-episode ones.
#[test]
fn our_reader_reads_both_versions_back() {
    use data::lerobot::V2Writer;
    use data::lerobot::read::{Dataset, Version};
    let tmp = tempfile::tempdir().unwrap();
    let (one, split, v2) = (tmp.path().join("one"), tmp.path().join("split"), tmp.path().join("v2"));
    write(&one, None);
    write(&split, Some((1e-6, 1e-6)));
    let mut w = V2Writer::create(&v2, spec()).unwrap();
    for (e, &n) in LENS.iter().enumerate() {
        let s: Vec<Vec<f32>> = (0..n).map(|t| state(e, t)).collect();
        let a: Vec<Vec<f32>> = (0..n).map(|t| state(e, (t + 1).min(n - 1))).collect();
        w.add_episode(["pick the mug", "place the mug"][e], &s, &a, &mut |c, t| Ok(frame(e, c, t))).unwrap();
    }
    w.finish().unwrap();
    for (root, version) in [(&one, Version::V30), (&split, Version::V30), (&v2, Version::V21)] {
        let d = Dataset::open(root).unwrap();
        assert_eq!((d.version, d.fps, d.episodes.len()), (version, 30, 2));
        assert_eq!(d.state_names[0], "joint_0");
        assert_eq!(
            d.video_keys,
            vec!["observation.images.hand_left", "observation.images.hand_right", "observation.images.head"]
        );
        for (e, &n) in LENS.iter().enumerate() {
            assert_eq!((d.episodes[e].length, d.episodes[e].task.as_str()), (n, ["pick the mug", "place the mug"][e]));
            let (s, a) = d.rows(e).unwrap();
            assert_eq!(s, (0..n).map(|t| state(e, t)).collect::<Vec<_>>(), "{}: episode {e}", root.display());
            assert_eq!(a[n - 1], state(e, n - 1));
            for (c, cam) in CAMS.iter().enumerate() {
                let f = d.frames(e, &format!("observation.images.{cam}")).unwrap();
                assert_eq!(f.len(), n);
                for t in [0, n / 2, n - 1] {
                    let want = colour(e, c, t);
                    let got = f[t].pixel(32, 32);
                    let err = (0..3).map(|k| (got[k] as i32 - want[k] as i32).abs()).max().unwrap();
                    assert!(err <= 8, "{}: episode {e} {cam} frame {t}: {got:?} vs {want:?}", root.display());
                }
            }
        }
        // The bulk reads (each file once) equal the per-episode ones.
        let rows: Vec<_> = (0..2).map(|e| d.rows(e).unwrap()).collect();
        assert_eq!(d.rows_all().unwrap(), rows, "{}", root.display());
        for cam in CAMS {
            let key = format!("observation.images.{cam}");
            let each: Vec<_> = (0..2).map(|e| d.frames(e, &key).unwrap()).collect();
            assert!(d.frames_all(&key).unwrap() == each, "{}: {key}", root.display());
        }
    }
}
