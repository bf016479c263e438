//! Other depth sources of a source demo: Metric-VGGT on every frame (the `vggt_A` tiny weights,
//! random, so only the geometry and the filtering are checked) and an externally inpainted
//! background aligned by the plane-scale rule.

use data::synth::{Flavor, ParamLayout, SynthConfig};
use edit::config::EditConfig;
use edit::robot::RobotModel;
use edit::source::{DepthSource, SourceDemo};
use std::path::Path;

#[path = "../../tests/support/fixtures.rs"]
mod fixtures;

fn synth(dir: &Path, w: u32, h: u32) -> String {
    let cfg = SynthConfig {
        flavor: Flavor::Real,
        episodes: 1,
        frames: 60,
        seed: 5,
        width: w,
        height: h,
        task_id: 9001,
        with_cup: false,
        param_layout: ParamLayout::Beta,
        scene_seed: None,
    };
    data::synth::generate(dir, &cfg, &|_, _| {}).unwrap().remove(0)
}

#[test]
fn metric_vggt_source_lifts_every_view_into_the_robot_world() {
    use burn::backend::Flex;
    let weights = fixtures::file("vggt_A/weights.safetensors");
    let tmp = tempfile::tempdir().unwrap();
    let ep = synth(tmp.path(), 640, 480);
    let dev = Default::default();
    let mut model = models::vggt::VggtConfig::preset("tiny").unwrap().init::<Flex>(&dev);
    model.load_checkpoint(&weights).unwrap();
    let calls = std::sync::Mutex::new(0);
    let s = SourceDemo::reconstruct(tmp.path(), "9001", &ep, &model, &dev, 30.0, Some(2), &|_, _| {
        *calls.lock().unwrap() += 1
    })
    .unwrap();
    assert_eq!((s.n, s.width, s.height, *calls.lock().unwrap()), (2, 518, 392, 2));
    let raw = data::agibot::RawEpisode::open(tmp.path(), "9001", &ep).unwrap();
    for f in 0..2 {
        // VGGT's world is the head camera of the call, so the head lands on its aligned pose.
        let d = (s.c2w[f][0].to_homogeneous() - raw.extrinsics[0][f].to_homogeneous()).norm();
        assert!(d < 1e-4, "frame {f}: {d}");
        for v in 0..3 {
            let zero = s.depth[f][v].iter().filter(|z| **z == 0.0).count() as f64 / s.depth[f][v].len() as f64;
            assert!(
                (0.25..0.4).contains(&zero),
                "view {v}: {zero} of pixels dropped by the 30th-percentile confidence filter"
            );
            assert!(s.depth[f][v].iter().all(|z| z.is_finite() && *z >= 0.0));
        }
    }
    assert_eq!(s.first_rgb[0].width, 518);
    // The paper's setting: the head's recorded depth replaces Metric-VGGT's head view, the wrist
    // views keep theirs. The grid's principal point sees the sensor's principal point.
    let wrist = [s.depth[0][1].clone(), s.depth[1][2].clone()];
    let (k, k0, w) = (s.intrinsics[0], raw.intrinsics[0], s.width);
    let h = s.with_sensor_head_depth(tmp.path()).unwrap();
    assert_eq!([h.depth[0][1].clone(), h.depth[1][2].clone()], wrist);
    for f in 0..2 {
        let sensor = raw.head_depth(f).unwrap();
        let (cx, cy) = (k.ppx.floor() as usize, k.ppy.floor() as usize);
        let (sx, sy) = (
            ((cx as f64 + 0.5 - k.ppx) / k.fx * k0.fx + k0.ppx) as usize,
            ((cy as f64 + 0.5 - k.ppy) / k.fy * k0.fy + k0.ppy) as usize,
        );
        assert_eq!(h.depth[f][0][cy * w + cx], sensor.metres[sy * sensor.width as usize + sx], "frame {f}");
        let valid = h.depth[f][0].iter().filter(|z| **z > 0.0).count() as f64 / h.depth[f][0].len() as f64;
        assert!(valid > 0.8, "frame {f}: {valid} of the head grid has sensor depth");
    }
}

#[test]
fn an_external_background_is_rescaled_to_frame_zero_by_the_table_plane() {
    let tmp = tempfile::tempdir().unwrap();
    let ep = synth(&tmp.path().join("s"), 160, 120);
    let src = SourceDemo::open(&tmp.path().join("s"), "9001", &ep, &DepthSource::Truth, None).unwrap();
    let cfg: EditConfig =
        data::config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/edit/synth_world.toml"), &[])
            .unwrap()
            .parse()
            .unwrap();
    let robot = RobotModel::load(&cfg.robot, Path::new(".")).unwrap();
    let parsed = edit::segments::parse_auto(&src.gripper, &cfg.moving_arms(), 30, 20, 20).unwrap();
    let seg = edit::segment::segment(&src, &robot, &cfg, &parsed).unwrap();
    // An "inpainted" background whose depth model got the scale 20 % short.
    let bgdir = tmp.path().join("bg");
    for (c, cam) in data::camera::CAMERAS.iter().enumerate() {
        let d = data::depth::DepthMap {
            width: 160,
            height: 120,
            metres: src.depth[0][c].iter().map(|z| z * 0.8).collect(),
        };
        data::depth::write_depth_png(&bgdir.join(format!("{cam}.png")), &d, data::depth::DepthUnit::Millimetre)
            .unwrap();
    }
    let (bg, scales) = edit::background::external(&src, &seg, &bgdir).unwrap();
    for s in scales {
        assert!((s - 1.25).abs() < 0.01, "{scales:?}");
    }
    let i = 60 * 160 + 80;
    assert!((bg.head[i] - src.depth[0][0][i]).abs() < 0.01);
    assert!(!bg.cloud.is_empty());
    let e = edit::background::external(&src, &seg, &tmp.path().join("nowhere")).err().unwrap().to_string();
    assert!(e.contains("head.png"), "{e}");
}
