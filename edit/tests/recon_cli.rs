//! `infer recon` end to end: a synthetic episode, the `vggt_A` tiny weights (random, so only the
//! pipeline and the geometry are checked), AgiBot 640×480 frames preprocessed to 518×392.

use std::path::PathBuf;
use std::process::Command;

#[path = "../../tests/support/fixtures.rs"]
mod fixtures;

fn weights() -> PathBuf {
    fixtures::file("vggt_A/weights.safetensors")
}

#[test]
fn recon_writes_depth_cameras_and_points_for_episode_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("synth");
    let bin = env!("CARGO_BIN_EXE_infer");
    let ok = |c: &mut Command| {
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    ok(Command::new(bin).args(["synth", "--frames", "60", "--width", "640", "--height", "480", "--out"]).arg(&root));
    let ep = root.join("observations/9001/1");
    let out = tmp.path().join("recon");
    ok(Command::new(bin)
        .args(["recon", "--preset", "tiny", "--weights"])
        .arg(weights())
        .arg("--episode")
        .arg(&ep)
        .args(["--frames", "0,30", "--known-intrinsics", "--out"])
        .arg(&out));
    for f in ["000000", "000030"] {
        let d = out.join(f);
        let depth = image::open(d.join("depth/head.png")).unwrap().to_luma16();
        assert_eq!(depth.dimensions(), (518, 392), "crop mode: width 518, height round(480·518/640/14)·14");
        let npy = std::fs::read(d.join("depth/hand_left.npy")).unwrap();
        assert_eq!(&npy[..6], b"\x93NUMPY");
        assert_eq!(npy.len() % 64, (518 * 392 * 4) % 64);
        let cams: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("cameras.json")).unwrap()).unwrap();
        // c2w is the inverse of w2c, and w2c's rotation is orthonormal (random weights predict
        // arbitrary poses, so no particular pose is expected).
        let m = |v: &serde_json::Value| nalgebra::Matrix4::from_fn(|i, j| v[i][j].as_f64().unwrap());
        let (w2c, c2w) = (m(&cams["hand_right"]["w2c"]), m(&cams["hand_right"]["c2w"]));
        assert!((w2c * c2w - nalgebra::Matrix4::identity()).norm() < 1e-6);
        let r = w2c.fixed_view::<3, 3>(0, 0).into_owned();
        assert!((r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-5);
        assert!(cams["world_frame"].as_str().unwrap().contains("first image"));
        // Known intrinsics: the episode's fx, fy scaled by 518/640 and 392/480.
        let fx = cams["head"]["intrinsics"]["fx"].as_f64().unwrap();
        assert!((fx - 322.32 * 518.0 / 640.0).abs() < 0.5, "fx {fx}");
        let ply = std::fs::read(d.join("points.ply")).unwrap();
        let head = String::from_utf8_lossy(&ply[..200]).to_string();
        let n: usize = head.lines().find_map(|l| l.strip_prefix("element vertex ")).unwrap().parse().unwrap();
        let total = 3 * 518 * 392;
        assert!(n > total / 3 && n <= total, "the 50th-percentile filter keeps about half: {n} of {total}");
    }

    // bf16 weights and activations: the same depth to bf16 precision.
    let out16 = tmp.path().join("recon_bf16");
    ok(Command::new(bin)
        .args(["recon", "--preset", "tiny", "--weights"])
        .arg(weights())
        .arg("--episode")
        .arg(&ep)
        .args(["--frames", "30", "--known-intrinsics", "--bf16", "--out"])
        .arg(&out16));
    let npy = |p: PathBuf| -> Vec<f32> {
        let b = std::fs::read(p).unwrap();
        let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
        b[10 + hl..].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
    };
    let (a, b) = (npy(out.join("000030/depth/head.npy")), npy(out16.join("000030/depth/head.npy")));
    let scale = a.iter().fold(0f32, |m, v| m.max(v.abs()));
    let err = a.iter().zip(&b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale;
    assert!(err < 0.05 && err > 0.0, "bf16 vs f32 relative max error {err}");
}
