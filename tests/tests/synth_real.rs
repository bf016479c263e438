//! The synthetic world written in the AgiBot-World raw layout, read back through the raw-release
//! reader, and checked against its own ground truth.

use data::agibot::RawEpisode;
use data::depth::{DepthUnit, read_depth_png};
use data::geom::QuatOrder;
use data::robot::{g1, urdf};
use data::synth::Flavor;
use nalgebra::Point3;
use r2e2r_tests::{generate, small};

#[test]
fn real_episode_reads_through_the_raw_release_reader_and_matches_ground_truth() {
    let cfg = small(Flavor::Real, 3);
    let (dir, ids) = generate(&cfg);
    let root = dir.path();
    let ep = RawEpisode::open(root, "9001", &ids[0]).expect("raw reader opens the synthetic episode");
    assert_eq!(ep.n_frames, 60);
    assert!(ep.has_depth);
    assert_eq!(ep.video[0].codec, "libdav1d");
    assert_eq!((ep.video[0].width, ep.video[0].height), (128, 96));
    assert!(ep.intrinsics[0].fx != ep.intrinsics[0].fy, "AgiBot intrinsics are anisotropic");
    assert_eq!(ep.task.label_info.action_config.len(), 2);
    assert_eq!(ep.task.label_info.action_config[0].skill, "Pick");

    // state/end = FK(flange) of state/joint, quaternions xyzw.
    let rob = urdf::read_urdf(&root.join(format!("ground_truth/9001/{}/robot.urdf", ids[0]))).unwrap();
    let p = &ep.proprio;
    for t in [0, 30, 59] {
        let q = g1::joint_values(
            p.joint_position.row(t),
            [p.head_position.row(t)[0], p.head_position.row(t)[1]],
            [p.waist_position.row(t)[0], p.waist_position.row(t)[1]],
            [0.0, 0.0],
        );
        let fl = rob.link_pose(&q, g1::RIGHT_FLANGE).unwrap();
        let pos = &p.end_position.data[t * 6 + 3..t * 6 + 6];
        assert!((fl.translation.vector - nalgebra::Vector3::from_column_slice(pos)).norm() < 1e-9);
        let o = &p.end_orientation.data[t * 8 + 4..t * 8 + 8];
        let qq = QuatOrder::Xyzw.to_quat([o[0], o[1], o[2], o[3]]);
        assert!(qq.angle_to(&fl.rotation) < 1e-9);
    }
    // The gripper closes (state ≈0 → >50) inside the Pick segment, with the 0/1 command.
    let g: Vec<f64> = (0..60).map(|t| p.effector_position.row(t)[1]).collect();
    let pick = &ep.task.label_info.action_config[0];
    assert!(g[0] < 1.0 && g[pick.end_frame - 1] > 25.0, "{g:?}");
    let cmd = p.action_effector_full(&ep.paths.proprio).unwrap();
    assert!(cmd.data.iter().all(|c| *c == 0.0 || *c == 1.0) && cmd.data.contains(&1.0));

    // Sensor depth vs clean ground truth: mostly within noise, with holes.
    let gt_dir = root.join(format!("ground_truth/9001/{}", ids[0]));
    let (mut close, mut valid, mut holes) = (0, 0, 0);
    for t in [5, 40] {
        let sensor = ep.head_depth(t).unwrap();
        let clean = read_depth_png(&gt_dir.join(format!("depth/head/{t:06}.png")), DepthUnit::TenthMillimetre).unwrap();
        for (s, c) in sensor.metres.iter().zip(&clean.metres) {
            if *c > 0.0 && *c < 4.0 {
                if *s == 0.0 {
                    holes += 1;
                } else {
                    valid += 1;
                    if (s - c).abs() < 0.02 {
                        close += 1;
                    }
                }
            }
        }
    }
    assert!(holes > 0 && (holes as f64) < 0.4 * (valid + holes) as f64, "holes {holes} valid {valid}");
    assert!(close as f64 > 0.97 * valid as f64, "close {close} of {valid}");

    // Ground-truth camera poses vs the reported ones: a small constant calibration drift.
    let cams: serde_json::Value = serde_json::from_slice(&std::fs::read(gt_dir.join("cameras.json")).unwrap()).unwrap();
    for (c, cam) in ["head", "hand_left", "hand_right"].iter().enumerate() {
        let m = &cams[cam]["c2w"][10];
        let t_gt =
            nalgebra::Vector3::new(m[0][3].as_f64().unwrap(), m[1][3].as_f64().unwrap(), m[2][3].as_f64().unwrap());
        let d = (ep.extrinsics[c][10].translation.vector - t_gt).norm();
        assert!(d > 1e-6 && d < 0.02, "{cam} drift {d}");
    }

    // Back-projecting the clean head depth of the table (instance 1) gives points on the table top.
    let scene: serde_json::Value = serde_json::from_slice(&std::fs::read(gt_dir.join("scene.json")).unwrap()).unwrap();
    let h = scene["table"]["height"].as_f64().unwrap();
    let (_, _, inst) = data::synth::truth::read_instance_png(&gt_dir.join("instance/head/000000.png")).unwrap();
    let clean = read_depth_png(&gt_dir.join("depth/head/000000.png"), DepthUnit::TenthMillimetre).unwrap();
    let k = ep.intrinsics[0];
    let m = &cams["head"]["c2w"][0];
    let c2w = nalgebra::Matrix4::from_fn(|i, j| m[i][j].as_f64().unwrap());
    let mut n_top = 0;
    for y in 0..96u32 {
        for x in 0..128u32 {
            let i = (y * 128 + x) as usize;
            let d = clean.metres[i] as f64;
            if inst[i] == 1 && d > 0.0 {
                let pc = k.unproject(x as f64, y as f64, d);
                let pw = c2w.transform_point(&Point3::from(pc.coords));
                if (pw.z - h).abs() < 2e-3 {
                    n_top += 1;
                }
            }
        }
    }
    assert!(n_top > 1000, "table-top pixels on the plane: {n_top}");
}

#[test]
fn generation_is_deterministic_per_seed() {
    let cfg = small(Flavor::Real, 11);
    let (a, ids_a) = generate(&cfg);
    let (b, ids_b) = generate(&cfg);
    assert_eq!(ids_a, ids_b);
    let rel = format!("proprio_stats/9001/{}/proprio_stats.h5", ids_a[0]);
    assert_eq!(std::fs::read(a.path().join(&rel)).unwrap(), std::fs::read(b.path().join(&rel)).unwrap());
    for f in [
        "observations/9001/{}/depth/head_depth_000017.png",
        "parameters/9001/{}/parameters/camera/hand_left_extrinsic_params_aligned.json",
        "observations/9001/{}/videos/head_color.mp4",
    ] {
        let f = f.replace("{}", &ids_a[0]);
        assert_eq!(std::fs::read(a.path().join(&f)).unwrap(), std::fs::read(b.path().join(&f)).unwrap(), "{f}");
    }
    let (c, _) = generate(&small(Flavor::Real, 12));
    let rel_c = rel.replace(&ids_a[0], "120001");
    assert_ne!(std::fs::read(a.path().join(&rel)).unwrap(), std::fs::read(c.path().join(&rel_c)).unwrap());
}
