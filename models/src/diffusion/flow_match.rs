//! The flow-match Euler scheduler with Cosmos "RF scaling", as the authors' pipeline runs it
//! (`FlowMatchEulerDiscreteScheduler(use_karras_sigmas=True, shift=1)` with σ_max 80, σ_min
//! 0.002, ρ 7, `final_sigmas_type = "sigma_min"`):
//! - training table σ_k = (N_train − k)/N_train, drawn as `σ[⌊u·N_train⌋]`, u ~ U[0, 1);
//! - inference: N Karras σ from σ_max to σ_min, the appended final σ set to σ_min (so the last of
//!   the N network calls moves by dt = 0); timesteps σ·1000 locate the step;
//! - preconditioning t = σ/(1+σ), c_in = c_skip = 1 − t, c_out = −t: x0 = (1−t)·x − t·F(c_in·x, t);
//! - Euler: d = (x − x0)/σ, x ← x + (σ_next − σ)·d;
//! - memory frames are conditioned at σ_cond = 1e-4 (t = σ_cond/(1+σ_cond)).
//!
//! The constants are code, not config (a lost scheduler config is a known way to break
//! few-step sampling).

use burn::prelude::*;

#[derive(Clone, Debug, PartialEq)]
pub struct FlowMatch {
    pub sigma_max: f64,
    pub sigma_min: f64,
    pub rho: f64,
    pub num_train_timesteps: usize,
    /// σ of the clean conditioning (memory) frames.
    pub sigma_cond: f64,
}

impl Default for FlowMatch {
    fn default() -> Self {
        Self::cosmos()
    }
}

impl FlowMatch {
    /// The authors' configuration.
    pub fn cosmos() -> Self {
        FlowMatch { sigma_max: 80.0, sigma_min: 0.002, rho: 7.0, num_train_timesteps: 1000, sigma_cond: 1e-4 }
    }

    /// The training σ table, 1.0 … 1/N_train.
    pub fn train_sigmas(&self) -> Vec<f64> {
        let n = self.num_train_timesteps as f64;
        (0..self.num_train_timesteps).map(|k| (n - k as f64) / n).collect()
    }

    /// The training σ for a uniform draw `u ∈ [0, 1)` (shared by a sample's views).
    pub fn train_sigma(&self, u: f64) -> f64 {
        let k = ((u * self.num_train_timesteps as f64) as usize).min(self.num_train_timesteps - 1);
        (self.num_train_timesteps - k) as f64 / self.num_train_timesteps as f64
    }

    /// N Karras σ plus the final one (= σ_min): N + 1 entries.
    pub fn sigmas(&self, steps: usize) -> Vec<f64> {
        let (a, b) = (self.sigma_max.powf(1.0 / self.rho), self.sigma_min.powf(1.0 / self.rho));
        let mut s: Vec<f64> =
            (0..steps)
                .map(|i| {
                    if steps == 1 {
                        self.sigma_max
                    } else {
                        (a + i as f64 / (steps - 1) as f64 * (b - a)).powf(self.rho)
                    }
                })
                .collect();
        s.push(*s.last().expect("steps ≥ 1"));
        s
    }

    /// Scheduler timesteps σ·N_train of the N steps.
    pub fn timesteps(&self, steps: usize) -> Vec<f64> {
        self.sigmas(steps)[..steps].iter().map(|s| s * self.num_train_timesteps as f64).collect()
    }

    /// The network's timestep for noise level σ: t = σ/(1+σ).
    pub fn model_t(sigma: f64) -> f64 {
        sigma / (1.0 + sigma)
    }

    /// Per-latent-frame network timesteps: `n_mem` memory frames at σ_cond, then the rest at σ.
    pub fn frame_timesteps(&self, n_mem: usize, n_frames: usize, sigma: f64) -> Vec<f64> {
        (0..n_frames).map(|f| Self::model_t(if f < n_mem { self.sigma_cond } else { sigma })).collect()
    }

    /// c_in = 1 − t: the scale of the network input.
    pub fn c_in(t: f64) -> f64 {
        1.0 - t
    }

    /// x0 = (1 − t)·x − t·v from the network's velocity `v` at timestep t.
    pub fn x0<B: Backend, const D: usize>(x: Tensor<B, D>, v: Tensor<B, D>, t: f64) -> Tensor<B, D> {
        x.mul_scalar(1.0 - t) - v.mul_scalar(t)
    }

    /// The Euler direction d = (x − x0)/σ.
    pub fn direction<B: Backend, const D: usize>(x: Tensor<B, D>, x0: Tensor<B, D>, sigma: f64) -> Tensor<B, D> {
        (x - x0).div_scalar(sigma)
    }

    /// x + (σ_next − σ)·d.
    pub fn euler<B: Backend, const D: usize>(
        x: Tensor<B, D>,
        d: Tensor<B, D>,
        sigma: f64,
        sigma_next: f64,
    ) -> Tensor<B, D> {
        x + d.mul_scalar(sigma_next - sigma)
    }

    /// One sampling step from the network's velocity: (x_next, x0).
    pub fn step<B: Backend, const D: usize>(
        x: Tensor<B, D>,
        v: Tensor<B, D>,
        sigma: f64,
        sigma_next: f64,
    ) -> (Tensor<B, D>, Tensor<B, D>) {
        let x0 = Self::x0(x.clone(), v, Self::model_t(sigma));
        let d = Self::direction(x.clone(), x0.clone(), sigma);
        (Self::euler(x, d, sigma, sigma_next), x0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_shape_and_the_zero_final_step() {
        let f = FlowMatch::cosmos();
        let s = f.sigmas(6);
        assert_eq!(s.len(), 7);
        assert_eq!(s[0], 80.0);
        assert!((s[5] - 0.002).abs() < 1e-12 && s[6] == s[5], "the last move has dt = 0");
        assert!(s.windows(2).all(|w| w[0] >= w[1]));
        assert_eq!(f.train_sigmas()[0], 1.0);
        assert_eq!(f.train_sigma(0.0), 1.0);
        assert!((f.train_sigma(0.9999) - 0.001).abs() < 1e-12);
        let ft = f.frame_timesteps(4, 11, 80.0);
        assert!((ft[0] - 1e-4 / (1.0 + 1e-4)).abs() < 1e-15 && (ft[10] - 80.0 / 81.0).abs() < 1e-15);
    }
}
