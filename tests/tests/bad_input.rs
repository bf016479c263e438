//! Bad input gets a clear error naming the file (and field), and nothing is left half-written.

use data::agibot::RawEpisode;
use data::index::DatasetIndex;
use data::synth::Flavor;
use r2e2r_tests::{copy_dir, generate, small};
use std::path::Path;

fn err_of(root: &Path, ep: &str) -> String {
    RawEpisode::open(root, "9001", ep).expect_err("corrupt episode must not open").to_string()
}

#[test]
fn corrupt_episodes_are_reported_with_file_and_field() {
    let (dir, ids) = generate(&small(Flavor::Real, 5));
    let good = dir.path();
    let ep = &ids[0];
    let fresh = |name: &str| {
        let d = good.parent().unwrap().join(format!("{}_{name}", good.file_name().unwrap().to_string_lossy()));
        let _ = std::fs::remove_dir_all(&d);
        copy_dir(good, &d);
        d
    };
    let cam = |root: &Path, f: &str| root.join(format!("parameters/9001/{ep}/parameters/camera/{f}"));

    // Truncated HDF5.
    let r = fresh("trunc");
    let h5 = r.join(format!("proprio_stats/9001/{ep}/proprio_stats.h5"));
    let bytes = std::fs::read(&h5).unwrap();
    std::fs::write(&h5, &bytes[..bytes.len() / 3]).unwrap();
    let e = err_of(&r, ep);
    assert!(e.contains("proprio_stats.h5"), "{e}");

    // Missing JSON field.
    let r = fresh("field");
    let p = cam(&r, "head_intrinsic_params.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    v["intrinsic"].as_object_mut().unwrap().remove("ppy");
    std::fs::write(&p, serde_json::to_vec(&v).unwrap()).unwrap();
    let e = err_of(&r, ep);
    assert!(e.contains("head_intrinsic_params.json") && e.contains("intrinsic.ppy"), "{e}");

    // Wrong frame count: one aligned extrinsic too few.
    let r = fresh("count");
    let p = cam(&r, "hand_left_extrinsic_params_aligned.json");
    let mut v: Vec<serde_json::Value> = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    v.pop();
    std::fs::write(&p, serde_json::to_vec(&v).unwrap()).unwrap();
    let e = err_of(&r, ep);
    assert!(e.contains("hand_left_extrinsic_params_aligned.json") && e.contains("59") && e.contains("60"), "{e}");

    // Missing depth frame.
    let r = fresh("depth");
    std::fs::remove_file(r.join(format!("observations/9001/{ep}/depth/head_depth_000033.png"))).unwrap();
    let e = err_of(&r, ep);
    assert!(e.contains("depth") && e.contains("59") && e.contains("60"), "{e}");

    // Unreadable video.
    let r = fresh("video");
    std::fs::write(r.join(format!("observations/9001/{ep}/videos/hand_right_color.mp4")), b"\0\0\0\x18ftypmp42garbage")
        .unwrap();
    let e = err_of(&r, ep);
    assert!(e.contains("hand_right_color.mp4"), "{e}");

    // The index keeps going: the bad episode is listed with its reason, good ones are usable.
    let idx = DatasetIndex::scan(&r).unwrap();
    assert_eq!(idx.entries.len(), 1);
    assert!(idx.entries[0].error.as_deref().unwrap().contains("hand_right_color.mp4"));
    assert_eq!(idx.episodes().count(), 0);
    for d in ["trunc", "field", "count", "depth", "video"] {
        let _ = std::fs::remove_dir_all(
            good.parent().unwrap().join(format!("{}_{d}", good.file_name().unwrap().to_string_lossy())),
        );
    }
}

#[test]
fn index_is_cached_and_rebuilt_when_episodes_change() {
    let mut cfg = small(Flavor::Real, 6);
    cfg.episodes = 2;
    let (dir, ids) = generate(&cfg);
    let cache = dir.path().join("index_cache.json");
    let a = DatasetIndex::open(dir.path(), Some(&cache)).unwrap();
    assert_eq!(a.episodes().count(), 2);
    assert_eq!(a.total_frames(), 120);
    // A cached open does not rescan: poison an episode without changing the fingerprint.
    let ap = dir.path().join(format!("parameters/9001/{}/parameters/camera/head_intrinsic_params.json", ids[0]));
    std::fs::write(&ap, b"{}").unwrap();
    let b = DatasetIndex::open(dir.path(), Some(&cache)).unwrap();
    assert_eq!(b.episodes().count(), 2, "served from the cache");
    // Changing the set of episodes invalidates the cache.
    std::fs::remove_dir_all(dir.path().join(format!("proprio_stats/9001/{}", ids[1]))).unwrap();
    let c = DatasetIndex::open(dir.path(), Some(&cache)).unwrap();
    assert_eq!(c.entries.len(), 1);
    assert!(c.entries[0].error.as_deref().unwrap().contains("intrinsic"));
    assert_eq!(a.shard(0, 2).len() + a.shard(1, 2).len(), 2);
    assert_eq!(a.shard(1, 2)[0].episode_id, ids[1]);
}

#[test]
fn failed_writes_leave_nothing_behind_and_generation_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("x/out.bin");
    let r = data::atomic::write_with(&target, |tmp| {
        std::fs::write(tmp, b"partial").unwrap();
        Err(data::DataError::invalid(tmp, "simulated failure"))
    });
    assert!(r.is_err());
    assert_eq!(std::fs::read_dir(dir.path().join("x")).unwrap().count(), 0, "no temp or partial file left");

    let v =
        data::video::VideoWriter::create(&dir.path().join("v.mp4"), data::video::VideoCodec::H264, 64, 64, 30).unwrap();
    drop(v);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().filter(|e| e.as_ref().unwrap().path().is_file()).count(), 0);

    // A generation into a folder that already holds the complete episode keeps it (resume).
    let cfg = small(Flavor::Real, 8);
    let (g, ids) = generate(&cfg);
    let h5 = g.path().join(format!("proprio_stats/9001/{}/proprio_stats.h5", ids[0]));
    let before = std::fs::metadata(&h5).unwrap().modified().unwrap();
    data::synth::generate(g.path(), &cfg, &|_, _| {}).unwrap();
    assert_eq!(std::fs::metadata(&h5).unwrap().modified().unwrap(), before);
    assert!(!g.path().join(".staging").join(&ids[0]).exists());
}
