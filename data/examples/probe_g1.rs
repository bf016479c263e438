use data::robot::g1;
fn main() {
    let rob = g1::robot();
    let l = [-1.0610, 0.6017, 0.2783, -1.2697, 0.7225, 1.4796, -0.1850];
    let r = [1.0736, -0.6105, -0.2793, 1.2836, -0.7302, -1.4487, 0.1876];
    let arms: Vec<f64> = l.iter().chain(r.iter()).copied().collect();
    let q = g1::joint_values(&arms, [0.0, 0.4363], [0.5061, 0.27], [0.0, 0.0]);
    for link in [g1::LEFT_FLANGE, g1::RIGHT_FLANGE, g1::CAMERA_LINKS[0], g1::CAMERA_LINKS[1], g1::CAMERA_LINKS[2], "head_pitch_link"] {
        let p = rob.link_pose(&q, link).unwrap();
        let m = p.rotation.to_rotation_matrix();
        println!("{link}: t={:.3?} z-axis={:.3?} x-axis={:.3?}", p.translation.vector.as_slice(), m.matrix().column(2).as_slice(), m.matrix().column(0).as_slice());
    }
}
