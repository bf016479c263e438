//! The synthetic world in the AgiBot-DigitalWorld layout, read back through the sim reader.

use data::depth::{DepthUnit, read_depth_png};
use data::digital_world::SimEpisode;
use data::robot::g1;
use data::synth::Flavor;
use r2e2r_tests::{generate, small};

#[test]
fn sim_episode_reads_back_with_clean_depth_for_every_view_and_exact_poses() {
    let cfg = small(Flavor::Sim, 4);
    let (dir, ids) = generate(&cfg);
    let twin = data::synth::write_sim::twin(&cfg);
    let ep = SimEpisode::open(dir.path(), &twin, &ids[0]).expect("sim reader opens the synthetic episode");
    assert_eq!(ep.n_frames, 60);
    assert_eq!(ep.video[1].codec, "hevc");
    assert_eq!(ep.joint_names[4], "Joint1_l");
    assert_eq!(ep.joint_names[5], "Joint1_r");
    assert_eq!(ep.task.label_info.action_config[1].skill, "Place");
    // Joints map back to FK: flange pose from the arm joints equals state/end (wxyz read).
    let rob = g1::robot();
    for t in [0, 45] {
        let arms = ep.arm_joints(t).unwrap();
        let head = [ep.joint(t, "joint_head_yaw").unwrap(), ep.joint(t, "joint_head_pitch").unwrap()];
        let waist = [ep.joint(t, "joint_body_pitch").unwrap(), ep.joint(t, "joint_lift_body").unwrap()];
        let q = g1::joint_values(&arms, head, waist, [0.0, 0.0]);
        let fl = rob.link_pose(&q, g1::RIGHT_FLANGE).unwrap();
        // float32 storage: ~1e-6 relative.
        assert!((fl.translation.vector - ep.end_poses[t][1].translation.vector).norm() < 1e-5);
        assert!(fl.rotation.angle_to(&ep.end_poses[t][1].rotation) < 1e-5);
    }
    // Sim depth (mm) equals the 0.1 mm ground truth to quantisation, in every view.
    let gt = dir.path().join(format!("ground_truth/{twin}/{}", ids[0]));
    for (c, cam) in ["head", "hand_left", "hand_right"].iter().enumerate() {
        let d = ep.depth(20, c).unwrap();
        let g = read_depth_png(&gt.join(format!("depth/{cam}/000020.png")), DepthUnit::TenthMillimetre).unwrap();
        let max = d
            .metres
            .iter()
            .zip(&g.metres)
            .filter(|(_, g)| **g > 0.0 && **g < 65.0)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(max <= 0.00056, "{cam}: {max}");
        assert!(d.metres.iter().filter(|v| **v > 0.0).count() > d.metres.len() / 2);
    }
    // parameter.json extrinsics are the exact frame-0 poses.
    let cams: serde_json::Value = serde_json::from_slice(&std::fs::read(gt.join("cameras.json")).unwrap()).unwrap();
    let m = &cams["hand_left"]["c2w"][0];
    let t_gt = nalgebra::Vector3::new(m[0][3].as_f64().unwrap(), m[1][3].as_f64().unwrap(), m[2][3].as_f64().unwrap());
    assert!((ep.extrinsics[1][0].translation.vector - t_gt).norm() < 1e-9);
    let f = ep.frames(0, &[59]).unwrap();
    assert_eq!((f[0].width, f[0].height), (128, 96));
}

#[test]
fn synthetic_episodes_export_to_metric_vggt_frame_folders() {
    use data::frames::{Variant, list_samples, read_frame};
    for (flavor, variant) in [(Flavor::Real, Variant::Real), (Flavor::Sim, Variant::Sim)] {
        let cfg = small(flavor, 9);
        let (dir, ids) = generate(&cfg);
        let out = tempfile::tempdir().unwrap();
        let n = data::synth::export::export_frames(dir.path(), flavor, out.path(), 20).unwrap();
        assert_eq!(n, 3);
        let s = list_samples(out.path()).unwrap();
        assert_eq!(s.iter().map(|x| x.2).collect::<Vec<_>>(), vec![0, 20, 40]);
        assert_eq!(s[0].1, ids[0]);
        let v = read_frame(out.path(), variant, &s[1].0, &s[1].1, 20, &["head", "hand_left", "hand_right"]).unwrap();
        // Wrist depth is metric and dense; the head view's points land in front of the camera.
        for fv in &v {
            let valid = fv.depth.metres.iter().filter(|d| **d > 0.0).count();
            assert!(valid > fv.depth.metres.len() / 3, "{} valid {valid}", fv.view);
            assert!(fv.intrinsics.fx != fv.intrinsics.fy);
        }
        let gt = dir.path().join(match flavor {
            Flavor::Real => format!("ground_truth/9001/{}", ids[0]),
            Flavor::Sim => format!("ground_truth/{}/{}", data::synth::write_sim::twin(&cfg), ids[0]),
        });
        let cams: serde_json::Value = serde_json::from_slice(&std::fs::read(gt.join("cameras.json")).unwrap()).unwrap();
        let m = &cams["hand_right"]["c2w"][20];
        let t_gt =
            nalgebra::Vector3::new(m[0][3].as_f64().unwrap(), m[1][3].as_f64().unwrap(), m[2][3].as_f64().unwrap());
        let d = (v[2].c2w.translation.vector - t_gt).norm();
        match flavor {
            Flavor::Sim => assert!(d < 1e-5, "sim poses are exact: {d}"),
            Flavor::Real => assert!(d > 1e-6 && d < 0.02, "real poses carry the calibration drift: {d}"),
        }
        if flavor == Flavor::Real {
            // --truth: the same layout with exact poses and the clean head depth.
            let tout = tempfile::tempdir().unwrap();
            data::synth::export::export_frames_with(dir.path(), flavor, tout.path(), 20, true).unwrap();
            let t =
                read_frame(tout.path(), variant, &s[1].0, &s[1].1, 20, &["head", "hand_left", "hand_right"]).unwrap();
            assert!((t[2].c2w.translation.vector - t_gt).norm() < 1e-5, "truth export: exact poses");
            let clean =
                data::depth::read_depth_png(&gt.join("depth/head/000020.png"), data::depth::DepthUnit::TenthMillimetre)
                    .unwrap();
            let worst = t[0].depth.metres.iter().zip(&clean.metres).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
            assert!(worst <= 0.0006, "truth head depth is the clean one to mm quantisation: {worst}");
            let sensor_diff =
                v[0].depth.metres.iter().zip(&clean.metres).filter(|(a, b)| (*a - *b).abs() > 0.002).count();
            assert!(sensor_diff > 100, "the sensor export differs from the truth ({sensor_diff} pixels)");
        }
    }
}
