//! Parity of the flow-match scheduler with every `flow_match_*` fixture (the authors' configured
//! `FlowMatchEulerDiscreteScheduler` and the pipeline's RF preconditioning), through
//! `models::diffusion::FlowMatch`. Schedules for every N the fixture has (`sigmas_<N>`), and
//! every recorded Euler step (`step<k>_*`, located in the schedule by its σ). Tolerances: σ,
//! timesteps and t 1e-6 relative (f64 here against f32 records); x0, x_next 1e-5 of scale; d
//! 1e-5 · max(1, 0.02/σ) (cancellation at small σ).

use burn::prelude::*;
use models::diffusion::FlowMatch;
use r2e2r_tests::{B, device, fixture_dirs, read_tensor, rel_max_err};

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-12)
}

#[test]
fn sigma_schedules_and_euler_steps_match_the_reference() {
    let f = FlowMatch::cosmos();
    for dir in fixture_dirs("flow_match_") {
        let path = dir.join("outputs.safetensors");
        let bytes = std::fs::read(&path).unwrap();
        let names: Vec<String> =
            safetensors::SafeTensors::deserialize(&bytes).unwrap().names().into_iter().map(|s| s.to_string()).collect();
        let (_, train) = read_tensor(&path, "train_sigmas");
        let ours = f.train_sigmas();
        assert_eq!(train.len(), ours.len());
        assert!(train.iter().zip(&ours).all(|(a, b)| rel(*a as f64, *b) < 1e-6), "train table");
        let mut schedules = vec![];
        for n in names.iter().filter_map(|k| k.strip_prefix("sigmas_")).map(|n| n.parse::<usize>().unwrap()) {
            let (_, want) = read_tensor(&path, &format!("sigmas_{n}"));
            let got = f.sigmas(n);
            assert_eq!(want.len(), got.len(), "N = {n}");
            for (a, b) in got.iter().zip(&want) {
                assert!(rel(*a, *b as f64) < 1e-6, "N = {n}: σ {a} vs {b}");
            }
            let (_, ts) = read_tensor(&path, &format!("timesteps_{n}"));
            assert!(f.timesteps(n).iter().zip(&ts).all(|(a, b)| rel(*a, *b as f64) < 1e-6), "timesteps N = {n}");
            let (_, mt) = read_tensor(&path, &format!("model_t_{n}"));
            assert!(
                got[..n].iter().zip(&mt).all(|(s, t)| rel(FlowMatch::model_t(*s), *t as f64) < 1e-6),
                "model t N = {n}"
            );
            schedules.push(got);
        }
        assert!(!schedules.is_empty(), "{}: no sigmas_<N>", path.display());
        let steps: Vec<String> = names.iter().filter_map(|k| k.strip_suffix("_x_next")).map(str::to_string).collect();
        assert!(!steps.is_empty(), "{}: no recorded steps", path.display());
        let dev = device();
        for st in steps {
            let g = |n: &str| read_tensor(&path, &format!("{st}_{n}"));
            let (shape, x) = g("x");
            let (_, v) = g("v");
            let (sigma, sigma_next) = (g("sigma").1[0] as f64, g("sigma_next").1[0] as f64);
            // The step's σ pair is consecutive in one of the schedules.
            let k = schedules
                .iter()
                .find_map(|s| s.windows(2).position(|w| rel(w[0], sigma) < 1e-6 && rel(w[1], sigma_next) < 1e-6))
                .unwrap_or_else(|| panic!("{st}: σ {sigma} → {sigma_next} in no schedule"));
            let t = |d: Vec<f32>| Tensor::<B, 1>::from_floats(d.as_slice(), &dev);
            let (sig, sig_n) =
                (schedules.iter().find(|s| s.len() > k + 1 && rel(s[k], sigma) < 1e-6).unwrap()[k], sigma_next);
            let x0 = FlowMatch::x0(t(x.clone()), t(v.clone()), FlowMatch::model_t(sig));
            let d = FlowMatch::direction(t(x.clone()), x0.clone(), sig);
            let (next, x0b) = FlowMatch::step(t(x.clone()), t(v), sig, sig_n);
            let host = |t: Tensor<B, 1>| t.into_data().to_vec::<f32>().unwrap();
            for (name, got) in [("x0", host(x0)), ("d", host(d)), ("x_next", host(next)), ("x0", host(x0b))] {
                let (ws, want) = g(name);
                let e = rel_max_err(&format!("{st}_{name}"), &shape, &got, &ws, &want);
                // d = (x − x0)/σ cancels at small σ: f32 rounding of x and x0 (≈ 6e-8 of |x|)
                // is divided by σ, so its tolerance grows as 0.02/σ below σ = 0.02.
                let tol = if name == "d" { 1e-5 * (0.02 / sig).max(1.0) } else { 1e-5 };
                assert!(e < tol, "{}: {st}_{name} {e:.2e} (tolerance {tol:.1e})", dir.display());
            }
        }
    }
}
