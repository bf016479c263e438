//! The trajectory map describes the robot in use: on a synthetic episode its marker (the tool
//! point) lands on our G1's fingers in the head view, where the AgiBot gripper's 0.23 m would
//! put it several centimetres beyond them; the gripper state holds an object in the release's
//! range (0 open … ~120 closed).
//!
//! "On the fingers": near the middle of the finger pads, found by forward kinematics of the
//! synthetic robot, and inside the fingers' pixels (ground-truth instance mask) in the image.

use data::synth::{Flavor, SynthConfig};
use data::vgep::{DepthKind, Episode};
use nalgebra::Point3;
use r2e2r_tests::{generate, small};

/// Pixels of the right gripper's fingers in the head view's instance mask of frame `i`.
fn finger_pixels(gt: &std::path::Path, i: usize) -> Vec<(f64, f64)> {
    let names: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(gt.join("instances.json")).unwrap()).unwrap();
    let ids: Vec<u16> = names
        .as_object()
        .unwrap()
        .iter()
        .filter(|(_, n)| n.as_str().is_some_and(|n| n.contains("right_finger")))
        .map(|(k, _)| k.parse().unwrap())
        .collect();
    assert_eq!(ids.len(), 2, "two right finger links in {names}");
    let img = image::open(gt.join(format!("instance/head/{i:06}.png"))).unwrap().to_luma16();
    img.enumerate_pixels()
        .filter(|(_, _, p)| ids.contains(&p.0[0]))
        .map(|(x, y, _)| (x as f64 + 0.5, y as f64 + 0.5))
        .collect()
}

/// The middle of the right fingers' holding pads (the lower halves of their 7-cm boxes), by FK
/// of the synthetic robot at frame `t`'s joints: where the fingers hold an object.
fn pads_midpoint(p: &data::proprio::ProprioStats, t: usize) -> Point3<f64> {
    let row = |a: &data::h5::Array<f64>, w: usize| a.data[t * w..(t + 1) * w].to_vec();
    let (j, h, wa, g) =
        (row(&p.joint_position, 14), row(&p.head_position, 2), row(&p.waist_position, 2), row(&p.effector_position, 2));
    let q = data::robot::g1::joint_values(&j, [h[0], h[1]], [wa[0], wa[1]], [g[0], g[1]]);
    let robot = data::robot::g1::robot();
    let pad = |link: &str| robot.link_pose(&q, link).unwrap() * Point3::new(0.0, 0.0, 0.0525);
    let (a, b) = (pad("right_finger_a_link"), pad("right_finger_b_link"));
    nalgebra::center(&a, &b)
}

#[test]
fn the_trajectory_marker_lands_on_the_synthetic_fingers() {
    let cfg = SynthConfig { frames: 90, width: 320, height: 240, ..small(Flavor::Real, 3) };
    let (dir, ids) = generate(&cfg);
    let ep = Episode::open(dir.path(), "9001", &ids[0], &DepthKind::Truth, false).unwrap();
    assert_eq!(ep.tool_offset, data::robot::g1::TCP_OFFSET);
    let gt = dir.path().join("ground_truth/9001").join(&ids[0]);
    let prop = data::proprio::ProprioStats::read(
        &dir.path().join("proprio_stats/9001").join(&ids[0]).join("proprio_stats.h5"),
    )
    .unwrap();
    let k = ep.intrinsics[0];
    // Per visible frame: (pixels from the pads' midpoint, inside the fingers' bounding box) of
    // the marker with the robot's tool offset and with the released 0.23 m.
    let (mut ours, mut released) = (vec![], vec![]);
    for i in (0..ep.n).step_by(3) {
        let fingers = finger_pixels(&gt, i);
        if fingers.len() < 20 {
            continue;
        }
        let w2c = ep.c2w[i][0].inverse();
        let px = |p: Point3<f64>| k.project(&(w2c * p)).expect("in front of the head camera");
        let pads = px(pads_midpoint(&prop, i));
        let (x0, x1) = fingers.iter().fold((f64::INFINITY, 0f64), |(a, b), p| (a.min(p.0), b.max(p.0)));
        let (y0, y1) = fingers.iter().fold((f64::INFINITY, 0f64), |(a, b), p| (a.min(p.1), b.max(p.1)));
        let tool = ep.tools(i)[1];
        for (along, out) in [(ep.tool_offset, &mut ours), (data::vgep::TOOL_OFFSET, &mut released)] {
            let (u, v) = px(tool * Point3::new(0.0, 0.0, along - ep.tool_offset));
            out.push((
                ((u - pads.0).powi(2) + (v - pads.1).powi(2)).sqrt(),
                (x0..=x1).contains(&u) && (y0..=y1).contains(&v),
            ));
        }
    }
    assert!(ours.len() >= 10, "the fingers are visible in {} frames only", ours.len());
    let median = |v: &[(f64, bool)]| {
        let mut d: Vec<f64> = v.iter().map(|x| x.0).collect();
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    };
    let inside = |v: &[(f64, bool)]| v.iter().filter(|x| x.1).count() as f64 / v.len() as f64;
    let (d_ours, d_rel) = (median(&ours), median(&released));
    eprintln!(
        "marker: {d_ours:.1} px from the pads, inside the fingers {:.0} %; released 0.23 m: {d_rel:.1} px, {:.0} %",
        100.0 * inside(&ours),
        100.0 * inside(&released)
    );
    // The fingers are partly hidden by the mug and the arm in some frames.
    assert!(
        d_ours <= 1.5 && inside(&ours) >= 0.6,
        "marker {d_ours:.1} px from the pads, inside the fingers in {:.0} % of {} frames",
        100.0 * inside(&ours),
        ours.len()
    );
    assert!(
        d_rel >= 8.0 && inside(&released) < inside(&ours) - 0.2,
        "the released 0.23 m is {d_rel:.1} px off, inside in {:.0} %: the check would not tell them apart",
        100.0 * inside(&released)
    );
    // Holding the mug reads like the release's held objects.
    let peak = ep.gripper.iter().map(|g| g[1]).fold(0.0, f64::max);
    assert!((70.0..=120.0).contains(&peak), "peak right gripper state {peak}");
}
