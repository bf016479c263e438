//! Damped-least-squares inverse kinematics for one chain (the 7-DoF arms), with joint limits,
//! a seed, and random restarts when the seed does not converge. The Jacobian is taken by
//! central differences of FK (7 joints: 14 chain evaluations), cheap at this size.

use super::{JointValues, Robot};
use crate::geom::Pose;
use nalgebra::{DMatrix, DVector, Vector3, Vector6};
use rand::Rng;

#[derive(Clone, Debug)]
pub struct IkOptions {
    pub max_iters: usize,
    pub damping: f64,
    /// Position tolerance, m.
    pub pos_tol: f64,
    /// Rotation tolerance, rad.
    pub rot_tol: f64,
    /// Weight of the rotation error against metres.
    pub rot_weight: f64,
    pub restarts: usize,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions { max_iters: 200, damping: 0.05, pos_tol: 1e-4, rot_tol: 1e-3, rot_weight: 0.3, restarts: 8 }
    }
}

#[derive(Clone, Debug)]
pub struct IkSolution {
    pub q: JointValues,
    pub pos_err: f64,
    pub rot_err: f64,
    pub converged: bool,
}

/// 6-vector error (position, weighted rotation) of `link` (with `tool` offset) against `target`.
fn error(robot: &Robot, q: &JointValues, link: &str, tool: &Pose, target: &Pose, w: f64) -> Option<Vector6<f64>> {
    let p = robot.link_pose(q, link)? * tool;
    let dp: Vector3<f64> = target.translation.vector - p.translation.vector;
    let dr = (target.rotation * p.rotation.inverse()).scaled_axis() * w;
    Some(Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z))
}

/// The range of a joint without limits in the URDF (the URDF convention for "any angle").
#[allow(clippy::approx_constant)]
const UNLIMITED: (f64, f64) = (-3.14, 3.14);

/// Solve for the joints named `joints` so that `link ∘ tool` reaches `target` (root frame).
/// Other joints keep their values from `seed`.
pub fn solve(
    robot: &Robot,
    joints: &[&str],
    link: &str,
    tool: &Pose,
    target: &Pose,
    seed: &JointValues,
    opt: &IkOptions,
    rng: &mut impl Rng,
) -> IkSolution {
    let limits: Vec<(f64, f64)> =
        joints.iter().map(|n| robot.joint(n).map(|j| (j.lower, j.upper)).unwrap_or(UNLIMITED)).collect();
    let mut best: Option<IkSolution> = None;
    for attempt in 0..=opt.restarts {
        let mut q = seed.clone();
        if attempt > 0 {
            for (n, (lo, hi)) in joints.iter().zip(&limits) {
                let c = seed.get(*n).copied().unwrap_or(0.0);
                let spread = 0.5 * attempt as f64;
                q.insert((*n).into(), (c + rng.gen_range(-spread..spread)).clamp(*lo, *hi));
            }
        }
        let sol = descend(robot, joints, &limits, link, tool, target, q, opt);
        let better = best.as_ref().is_none_or(|b| sol.pos_err + sol.rot_err < b.pos_err + b.rot_err);
        let done = sol.converged;
        if better {
            best = Some(sol);
        }
        if done {
            break;
        }
    }
    best.expect("at least one attempt runs")
}

fn descend(
    robot: &Robot,
    joints: &[&str],
    limits: &[(f64, f64)],
    link: &str,
    tool: &Pose,
    target: &Pose,
    mut q: JointValues,
    opt: &IkOptions,
) -> IkSolution {
    let n = joints.len();
    let h = 1e-6;
    let w = opt.rot_weight;
    let mut e = error(robot, &q, link, tool, target, w).unwrap_or_else(Vector6::zeros);
    for _ in 0..opt.max_iters {
        let (pe, re) = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm() / w);
        if pe < opt.pos_tol && re < opt.rot_tol {
            break;
        }
        let mut jac = DMatrix::<f64>::zeros(6, n);
        for (c, name) in joints.iter().enumerate() {
            let v = q[*name];
            q.insert((*name).into(), v + h);
            let ep = error(robot, &q, link, tool, target, w).unwrap_or(e);
            q.insert((*name).into(), v - h);
            let em = error(robot, &q, link, tool, target, w).unwrap_or(e);
            q.insert((*name).into(), v);
            // e = target − f(q), so ∂f/∂q = −∂e/∂q.
            jac.set_column(c, &(-(ep - em) / (2.0 * h)));
        }
        let jt = jac.transpose();
        let a = &jac * &jt + DMatrix::<f64>::identity(6, 6) * (opt.damping * opt.damping);
        let Some(chol) = a.cholesky() else { break };
        let dq: DVector<f64> = &jt * chol.solve(&DVector::from_column_slice(e.as_slice()));
        let step = dq.norm().max(1e-12);
        let scale = (0.5 / step).min(1.0);
        for (c, name) in joints.iter().enumerate() {
            let (lo, hi) = limits[c];
            let v = (q[*name] + dq[c] * scale).clamp(lo, hi);
            q.insert((*name).into(), v);
        }
        e = error(robot, &q, link, tool, target, w).unwrap_or(e);
    }
    let (pos_err, rot_err) = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm() / w);
    IkSolution { q, pos_err, rot_err, converged: pos_err < opt.pos_tol * 10.0 && rot_err < opt.rot_tol * 10.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::g1;
    use rand::SeedableRng;

    #[test]
    fn ik_recovers_a_reachable_fk_pose() {
        let rob = g1::robot();
        let arms = [-1.06, 0.60, 0.28, -1.27, 0.72, 1.48, -0.18, 1.07, -0.61, -0.28, 1.28, -0.73, -1.45, 0.19];
        let q_true = g1::joint_values(&arms, [0.0, 0.4363], [0.5061, 0.27], [0.0, 0.0]);
        let target = rob.link_pose(&q_true, g1::RIGHT_FLANGE).unwrap();
        let mut seed = q_true.clone();
        for n in g1::RIGHT_JOINTS {
            *seed.get_mut(n).unwrap() += 0.25;
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let sol = solve(
            &rob,
            &g1::RIGHT_JOINTS,
            g1::RIGHT_FLANGE,
            &Pose::identity(),
            &target,
            &seed,
            &IkOptions::default(),
            &mut rng,
        );
        assert!(sol.converged, "pos {} rot {}", sol.pos_err, sol.rot_err);
        let got = rob.link_pose(&sol.q, g1::RIGHT_FLANGE).unwrap();
        assert!((got.translation.vector - target.translation.vector).norm() < 1e-3);
        for n in g1::RIGHT_JOINTS {
            let j = rob.joint(n).unwrap();
            assert!(sol.q[n] >= j.lower - 1e-12 && sol.q[n] <= j.upper + 1e-12);
        }
    }
}
