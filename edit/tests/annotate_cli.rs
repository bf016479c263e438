//! `infer annotate` end to end on a short synthetic episode with the `vggt_A` tiny weights
//! (random, so the layout and the geometry conventions are checked, not the depth's accuracy).

use std::process::Command;

#[path = "../../tests/support/fixtures.rs"]
mod fixtures;

mod common;

#[test]
fn annotate_writes_the_authors_layout() {
    let weights = fixtures::file("vggt_A/weights.safetensors");
    let tmp = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_infer");
    let root = tmp.path().join("synth");
    let o = Command::new(bin)
        .args(["synth", "--frames", "60", "--width", "640", "--height", "480", "--out"])
        .arg(&root)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = tmp.path().join("ann");
    let ann = || {
        Command::new(bin)
            .args(["annotate", "--preset", "tiny", "--weights"])
            .arg(&weights)
            .arg("--root")
            .arg(&root)
            .args(["--task", "9001", "--max-frames", "3", "--out"])
            .arg(&out)
            .output()
            .unwrap()
    };
    let o = ann();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ep = out.join("9001/1");
    for cam in ["head", "hand_left", "hand_right"] {
        for t in 0..3 {
            let d = image::open(ep.join(format!("{cam}_depth_ori/{t}.png"))).unwrap();
            assert_eq!((d.width(), d.height()), (518, 392));
            assert!(matches!(d, image::DynamicImage::ImageLuma16(_)));
            let c = image::open(ep.join(format!("{cam}_depth_canny/{t}.png"))).unwrap().to_luma8();
            assert!(c.pixels().all(|p| p[0] == 0 || p[0] == 255));
        }
        let npy = std::fs::read(ep.join(format!("{cam}_extrinsic.npy"))).unwrap();
        let hl = u16::from_le_bytes([npy[8], npy[9]]) as usize;
        let head = std::str::from_utf8(&npy[10..10 + hl]).unwrap();
        assert!(head.contains("'<f4'") && head.contains("(3, 3, 4)"), "{head}");
        let v: Vec<f32> = npy[10 + hl..].chunks(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        assert_eq!(v.len(), 36);
        if cam == "head" {
            // Relative to the head camera: the head's own extrinsic is [I | 0].
            for t in 0..3 {
                for i in 0..3 {
                    for j in 0..4 {
                        let want = if i == j { 1.0 } else { 0.0 };
                        assert!((v[t * 12 + i * 4 + j] - want).abs() < 1e-5);
                    }
                }
            }
        }
    }
    // The authors' loader counts every entry of the annotation root as a task.
    common::assert_clean_output(&out, false);
    // The video model's loader reads it back: depth in metres, the Canny PNGs, and the wrist
    // cameras as head c2w · inv(w2c relative to the head).
    let e =
        data::vgep::Episode::open(&root, "9001", "1", &data::vgep::DepthKind::Annotated(out.clone()), false).unwrap();
    assert_eq!(e.n, 3);
    let d = e.depth(2).unwrap();
    let png =
        data::depth::read_depth_png(&ep.join("hand_left_depth_ori/2.png"), data::depth::DepthUnit::Millimetre).unwrap();
    assert_eq!(d[1].metres, png.metres);
    assert_eq!(d[2].canny, image::open(ep.join("hand_right_depth_canny/2.png")).unwrap().to_luma8().into_raw());
    let raw = data::agibot::RawEpisode::open(&root, "9001", "1").unwrap();
    let (_, rel) = data::npy::read_f32(&ep.join("hand_left_extrinsic.npy")).unwrap();
    let m = &rel[12..24];
    let w2c = data::geom::pose_from_rt(
        [[m[0], m[1], m[2]], [m[4], m[5], m[6]], [m[8], m[9], m[10]]].map(|r| r.map(|x| x as f64)),
        [m[3] as f64, m[7] as f64, m[11] as f64],
    );
    let want = raw.extrinsics[0][1] * w2c.inverse();
    assert!(
        (e.c2w[1][1].translation.vector - want.translation.vector).norm() < 1e-9
            && e.c2w[1][1].rotation.angle_to(&want.rotation) < 1e-9
    );
    assert_eq!(e.c2w[1][0], raw.extrinsics[0][1]);
    // A complete episode is kept.
    let before = std::fs::metadata(ep.join("head_extrinsic.npy")).unwrap().modified().unwrap();
    assert!(ann().status.success());
    assert_eq!(std::fs::metadata(ep.join("head_extrinsic.npy")).unwrap().modified().unwrap(), before);
}
