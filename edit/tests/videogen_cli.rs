//! `infer videogen` from the command line: a tiny video model trained here generates an edited
//! demo (chunk by chunk, the first frame kept) and a synthetic episode measured against its
//! true frames; the off-by-four flag changes the later chunks only; a broken demo is named.

use burn::backend::{Autodiff, Flex};
use std::path::Path;
use std::process::Command;

mod common;

fn jpg(p: &Path) -> image::RgbImage {
    image::open(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())).to_rgb8()
}

#[test]
fn videogen_cli_generates_demos_and_measures_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_infer");
    let run = |args: &[&str]| Command::new(bin).args(args).output().unwrap();
    let root = tmp.path().join("world");
    let o = run(&[
        "synth",
        "--episodes",
        "2",
        "--frames",
        "60",
        "--width",
        "96",
        "--height",
        "72",
        "--seed",
        "3",
        "--out",
        root.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // A tiny model, a few steps (weights need not be good: the plumbing is under test).
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/videogen/synth_tiny.toml");
    let sets = vec![
        format!("data.roots=[\"{}\"]", root.display()),
        "data.val_episodes=1".into(),
        "data.batch_size=1".into(),
        "run.steps=2".into(),
        "run.eval_every=0".into(),
        "run.checkpoint_every=0".into(),
    ];
    let l = data::config::load(&base, &sets).unwrap();
    let cfg: train::videogen::config::VideogenConfig = l.parse().unwrap();
    let model = tmp.path().join("model");
    train::videogen::trainer::train::<Autodiff<Flex>>(
        &cfg,
        &l.resolved(),
        &model,
        false,
        None,
        &Default::default(),
        &mut |_| {},
    )
    .unwrap();
    std::fs::write(model.join("config.resolved.toml"), l.resolved()).unwrap();

    // An edited demo of episode 1.
    let edits = tmp.path().join("edits");
    let ecfg = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/edit/synth_world.toml");
    let o = run(&[
        "edit",
        "--config",
        ecfg,
        "--root",
        root.to_str().unwrap(),
        "--task",
        "9001",
        "--out",
        edits.to_str().unwrap(),
        "--demos",
        "1",
        "--set",
        "options.previews=false",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let demo = std::fs::read_dir(&edits)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .find(|p| p.join("depthmap.npz").exists())
        .expect("an edited demo");
    let out = tmp.path().join("gen");
    let (m, d, o_) = (model.to_str().unwrap(), demo.to_str().unwrap(), out.to_str().unwrap());
    let o = run(&["videogen", "--run", m, "--demo", d, "--out", o_, "--max-frames", "10", "--steps", "2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let g = out.join(demo.file_name().unwrap());
    for k in 0..10 {
        for v in ["head", "hand_left", "hand_right"] {
            let img = jpg(&g.join(format!("camera/{k}/{v}_color.jpg")));
            assert_eq!(img.dimensions(), (32, 24));
        }
    }
    assert!(!g.join("camera/10").exists());
    assert!(std::fs::metadata(g.join("preview.mp4")).unwrap().len() > 100);
    // Frame 0 is the demo's first frame (resized to the model's 32×24).
    let first =
        image::imageops::resize(&jpg(&demo.join("head_frame.png")), 32, 24, image::imageops::FilterType::Triangle);
    let gen0 = jpg(&g.join("camera/0/head_color.jpg"));
    let mad = first.as_raw().iter().zip(gen0.as_raw()).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>()
        / first.as_raw().len() as f64;
    assert!(mad < 12.0, "first frame differs by {mad}");
    // Existing outputs are kept.
    let o = run(&["videogen", "--run", m, "--demo", d, "--out", o_, "--max-frames", "10"]);
    assert!(o.status.success() && String::from_utf8_lossy(&o.stderr).contains("already generated"));

    // An episode, measured against its own frames; the released memory pairing differs only
    // after the first chunk (4 frames).
    let mut eps: Vec<String> = std::fs::read_dir(root.join("observations/9001"))
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    eps.sort();
    let ep = eps.last().unwrap().as_str();
    let gen_ep = |dir: &str, extra: &[&str]| {
        let p = tmp.path().join(dir);
        let mut a = vec![
            "videogen",
            "--run",
            m,
            "--root",
            root.to_str().unwrap(),
            "--task",
            "9001",
            "--episode",
            ep,
            "--out",
            p.to_str().unwrap(),
            "--max-frames",
            "10",
            "--steps",
            "2",
        ];
        a.extend_from_slice(extra);
        let o = run(&a);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        p.join(format!("9001_{ep}"))
    };
    let (fixed, released) = (gen_ep("ep_fixed", &[]), gen_ep("ep_released", &["--off-by-four"]));
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixed.join("metrics.json")).unwrap()).unwrap();
    assert!(metrics["psnr"].as_f64().unwrap().is_finite() && metrics["ssim"].as_f64().unwrap().is_finite());
    assert_eq!(metrics["frames"], 10);
    assert_eq!(image::open(fixed.join("compare.png")).unwrap().to_rgb8().dimensions(), (10 * 32 * 4, 6 * 24 * 4));
    for k in 1..=4 {
        assert_eq!(
            jpg(&fixed.join(format!("camera/{k}/head_color.jpg"))),
            jpg(&released.join(format!("camera/{k}/head_color.jpg"))),
            "chunk 0, frame {k}"
        );
    }
    assert!((5..10).any(|k| jpg(&fixed.join(format!("camera/{k}/head_color.jpg")))
        != jpg(&released.join(format!("camera/{k}/head_color.jpg")))));

    // The copy baseline: every frame is the first one, measured like a model's output and
    // worse than a perfect copy of the truth (the episode moves).
    let base = tmp.path().join("ep_copy");
    let o = run(&["videogen", "--baseline", "first-frame", "--size", "24", "32", "--max-frames", "10"]
        .into_iter()
        .chain(episode_args(root.to_str().unwrap(), ep, base.to_str().unwrap()))
        .collect::<Vec<_>>());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let b = base.join(format!("9001_{ep}"));
    let bm: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(b.join("metrics.json")).unwrap()).unwrap();
    assert_eq!((bm["frames"].as_u64(), bm["baseline"].as_str()), (Some(10), Some("FirstFrame")));
    let p = bm["psnr"].as_f64().unwrap();
    assert!(p.is_finite() && p > 5.0 && p < 60.0, "{p}");
    for k in 1..10 {
        assert_eq!(
            jpg(&b.join(format!("camera/{k}/hand_right_color.jpg"))),
            jpg(&b.join("camera/0/hand_right_color.jpg")),
            "frame {k}"
        );
    }
    let o = run(&[vec!["videogen"], episode_args(root.to_str().unwrap(), ep, base.to_str().unwrap())].concat());
    assert!(
        !o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--run"),
        "no model and no baseline is refused"
    );

    // A demo without its depth is refused, naming the file; nothing is left behind.
    let broken = tmp.path().join("broken");
    std::fs::create_dir_all(&broken).unwrap();
    for f in std::fs::read_dir(&demo).unwrap().filter_map(|e| e.ok()) {
        if f.file_name() != "depthmap.npz" && f.path().is_file() {
            std::fs::copy(f.path(), broken.join(f.file_name())).unwrap();
        }
    }
    let o = run(&[
        "videogen",
        "--run",
        m,
        "--demo",
        broken.to_str().unwrap(),
        "--out",
        tmp.path().join("gen2").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("depthmap.npz"), "{err}");
    assert!(!tmp.path().join("gen2/broken").exists());
    let gen2 = tmp.path().join("gen2");
    for (d, numbered) in [
        (root.as_path(), false),
        (edits.as_path(), true),
        (out.as_path(), true),
        (fixed.parent().unwrap(), false),
        (gen2.as_path(), false),
        (base.as_path(), false),
    ] {
        if d.exists() {
            common::assert_clean_output(d, numbered);
        }
    }
}

/// An episode of the synthetic world as `infer videogen` arguments, written under `out`.
fn episode_args<'a>(root: &'a str, ep: &'a str, out: &'a str) -> Vec<&'a str> {
    vec!["--root", root, "--task", "9001", "--episode", ep, "--out", out]
}
