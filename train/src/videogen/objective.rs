//! The training objective of the authors' trainer (`ActionDepthCannyWMTrainer.train`):
//! - σ per sample from the flow-match training table (`FlowMatch::train_sigma`), shared by the
//!   sample's views (views are folded into the batch: `B·V` rows, sample-major);
//! - noise tensor: future frames n ~ N(0, 1); the `n_mem` memory frames (1 − r)·x0 + r·n with
//!   r = linspace(r_s, r_e) over them, r_s ≤ r_e sorted draws of U(0, `noise_to_first_frame`);
//! - noisy input (1 − σ)·x0 + σ·noise, velocity target noise − x0;
//! - loss: mean over (C, T, H, W) of (F − target)²·(1 − cond_mask), then over `B·V` — as
//!   released the mean divides by all frames, memory ones included (scale T_future/T).

use burn::prelude::*;
use rand::Rng;

/// The memory frames' noise ratios r (sorted pair of U(0, `max`) draws, spread linearly).
pub fn memory_ratios(n_mem: usize, max: f64, rng: &mut impl Rng) -> Vec<f64> {
    let (mut a, mut b) =
        (rng.gen_range(0.0..max.max(f64::MIN_POSITIVE)), rng.gen_range(0.0..max.max(f64::MIN_POSITIVE)));
    if a > b {
        std::mem::swap(&mut a, &mut b);
    }
    (0..n_mem).map(|k| if n_mem == 1 { a } else { a + (b - a) * k as f64 / (n_mem - 1) as f64 }).collect()
}

/// Per-row, per-frame multipliers of the memory-frame mix: (x0 weight, noise weight), `[BV·T]`.
fn frame_weights(n_frames: usize, ratios: &[Vec<f64>]) -> (Vec<f32>, Vec<f32>) {
    let kx = ratios.iter().flat_map(|r| (0..n_frames).map(move |f| r.get(f).map_or(0.0, |r| 1.0 - r) as f32)).collect();
    let kn = ratios.iter().flat_map(|r| (0..n_frames).map(move |f| r.get(f).map_or(1.0, |r| *r) as f32)).collect();
    (kx, kn)
}

/// `x0`, `noise`: `[B·V, C, T, H, W]`; `sigma[b]` per sample (rows b·V … b·V+V−1); `ratios[r]`
/// the memory-frame noise ratios of row r (drawn per (b, v) row as released). Returns (noisy
/// input, velocity target).
pub fn noisy_and_target<B: Backend>(
    x0: Tensor<B, 5>,
    noise: Tensor<B, 5>,
    sigma: &[f64],
    views: usize,
    ratios: &[Vec<f64>],
) -> (Tensor<B, 5>, Tensor<B, 5>) {
    let [bv, _, t, _, _] = x0.dims();
    assert_eq!(ratios.len(), bv, "one ratio list per row");
    let dev = x0.device();
    let (kx, kn) = frame_weights(t, ratios);
    let kx = Tensor::<B, 1>::from_floats(kx.as_slice(), &dev).reshape([bv, 1, t, 1, 1]);
    let kn = Tensor::<B, 1>::from_floats(kn.as_slice(), &dev).reshape([bv, 1, t, 1, 1]);
    let noise_t = x0.clone() * kx + noise * kn;
    let s: Vec<f32> = (0..bv).map(|r| sigma[r / views] as f32).collect();
    let s = Tensor::<B, 1>::from_floats(s.as_slice(), &dev).reshape([bv, 1, 1, 1, 1]);
    let noisy = x0.clone() * (s.clone().neg() + 1.0) + noise_t.clone() * s;
    (noisy, noise_t - x0)
}

/// The released masked velocity MSE; `cond_mask[f]` is 1 for memory frames.
pub fn masked_mse<B: Backend>(pred: Tensor<B, 5>, target: Tensor<B, 5>, cond_mask: &[f32]) -> Tensor<B, 1> {
    masked_mse_rows(pred, target, cond_mask).mean()
}

/// The masked MSE of each row `[B·V]` (its mean over rows is `masked_mse`).
pub fn masked_mse_rows<B: Backend>(pred: Tensor<B, 5>, target: Tensor<B, 5>, cond_mask: &[f32]) -> Tensor<B, 1> {
    let t = cond_mask.len();
    let rows = pred.dims()[0];
    let keep: Vec<f32> = cond_mask.iter().map(|m| 1.0 - m).collect();
    let keep = Tensor::<B, 1>::from_floats(keep.as_slice(), &pred.device()).reshape([1, 1, t, 1, 1]);
    ((pred - target).powi_scalar(2) * keep).reshape([rows as i32, -1]).mean_dim(1).reshape([rows])
}

/// Training loss per noise level: `BUCKETS` equal-width σ buckets over (0, 1], averaged over
/// the samples that fell in each since the last `take`.
#[derive(Clone, Debug, Default)]
pub struct SigmaBuckets {
    sum: [f64; SigmaBuckets::N],
    count: [usize; SigmaBuckets::N],
}

impl SigmaBuckets {
    pub const N: usize = 8;
    pub fn bucket(sigma: f64) -> usize {
        ((sigma * Self::N as f64).ceil() as usize).clamp(1, Self::N) - 1
    }
    pub fn add(&mut self, sigma: f64, loss: f64) {
        let b = Self::bucket(sigma);
        self.sum[b] += loss;
        self.count[b] += 1;
    }
    /// The means (None for an empty bucket), and a reset.
    pub fn take(&mut self) -> Vec<Option<f64>> {
        let out = (0..Self::N).map(|b| (self.count[b] > 0).then(|| self.sum[b] / self.count[b] as f64)).collect();
        *self = Self::default();
        out
    }
}

/// The training degradation of a reference `[R, C, 1, h, w]`: gain and offset U(−a, a) per
/// (row, channel), a 3×3 box blur (edges averaged over the pixels inside) for half of the rows.
pub fn degrade_reference<B: Backend>(r: Tensor<B, 5>, a: f64, rng: &mut impl Rng) -> Tensor<B, 5> {
    let [rows, c, _, h, w] = r.dims();
    let dev = r.device();
    let u =
        |rng: &mut dyn rand::RngCore, n: usize| -> Vec<f32> { (0..n).map(|_| rng.gen_range(-a..a) as f32).collect() };
    let gain = Tensor::<B, 1>::from_floats(u(rng, rows * c).as_slice(), &dev).reshape([rows, c, 1, 1]);
    let offset = Tensor::<B, 1>::from_floats(u(rng, rows * c).as_slice(), &dev).reshape([rows, c, 1, 1]);
    let blur: Vec<f32> = (0..rows).map(|_| if rng.gen_bool(0.5) { 1.0 } else { 0.0 }).collect();
    let blur = Tensor::<B, 1>::from_floats(blur.as_slice(), &dev).reshape([rows, 1, 1, 1]);
    let x = r.reshape([rows, c, h, w]);
    let soft = burn::tensor::module::avg_pool2d(x.clone(), [3, 3], [1, 1], [1, 1], false, false);
    let x = soft * blur.clone() + x * (blur.neg() + 1.0);
    (x * (gain + 1.0) + offset).reshape([rows, c, 1, h, w])
}

#[cfg(test)]
mod tests {
    use super::*;
    // The build's CPU backend (Flex by default, LibTorch in a tch build).
    use models::backend::Inner as Flex;
    use rand::SeedableRng;

    #[test]
    fn noising_target_and_loss_follow_the_released_formulas() {
        let dev = Default::default();
        let (bv, c, t, h, w) = (4, 2, 5, 3, 3);
        let x0 = Tensor::<Flex, 5>::ones([bv, c, t, h, w], &dev).mul_scalar(2.0);
        let n = Tensor::<Flex, 5>::ones([bv, c, t, h, w], &dev).mul_scalar(-1.0);
        // Two samples × 2 views; sample 0 at σ = 1 (pure noise tensor), sample 1 at σ = 0.25.
        let (noisy, target) = noisy_and_target(x0.clone(), n.clone(), &[1.0, 0.25], 2, &vec![vec![0.0, 0.5]; 4]);
        let v = |x: Tensor<Flex, 5>, r: usize, f: usize| x.slice([r..r + 1, 0..1, f..f + 1, 0..1, 0..1]).into_scalar();
        // Memory frame 0 with r = 0 stays clean at any σ; frame 1 (r = 0.5) carries σ·r noise.
        assert_eq!(v(noisy.clone(), 0, 0), 2.0);
        assert!((v(noisy.clone(), 0, 1) - (0.5 * 2.0 + -0.5)).abs() < 1e-6);
        assert!((v(noisy.clone(), 2, 1) - (0.75 * 2.0 + 0.25 * 0.5)).abs() < 1e-6);
        // Future frames: (1 − σ)·x0 + σ·n, the same for both views of a sample.
        assert_eq!(v(noisy.clone(), 0, 4), -1.0);
        assert!((v(noisy.clone(), 3, 4) - (0.75 * 2.0 - 0.25)).abs() < 1e-6);
        assert_eq!(v(target.clone(), 1, 4), -3.0);
        // Loss: zero for a perfect prediction on future frames whatever the memory frames hold,
        // and the released 3/5 scale (2 memory of 5 frames) for a unit error everywhere.
        let mask = [1.0, 1.0, 0.0, 0.0, 0.0];
        let mut pred = target.clone();
        pred = pred.slice_assign([0..bv, 0..c, 0..2, 0..h, 0..w], Tensor::zeros([bv, c, 2, h, w], &dev));
        assert!(masked_mse(pred, target.clone(), &mask).into_scalar().abs() < 1e-9);
        let off = masked_mse(target.clone() + 1.0, target.clone(), &mask).into_scalar();
        assert!((off - 0.6).abs() < 1e-6, "{off}");
        let rows = masked_mse_rows(target.clone() + 1.0, target, &mask)
            .into_data()
            .convert::<f32>()
            .into_vec::<f32>()
            .unwrap();
        assert_eq!(rows.len(), bv);
        assert!(rows.iter().all(|r| (r - 0.6).abs() < 1e-6), "{rows:?}");
        let mut b = SigmaBuckets::default();
        for (s, l) in [(1.0, 2.0), (0.9, 4.0), (0.001, 1.0), (0.125, 3.0), (0.126, 5.0)] {
            b.add(s, l);
        }
        assert_eq!(b.take(), vec![Some(2.0), Some(5.0), None, None, None, None, None, Some(3.0)]);
        assert!(b.take().iter().all(Option::is_none), "taken buckets are reset");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..100 {
            let r = memory_ratios(4, 0.2, &mut rng);
            assert!(r.windows(2).all(|p| p[0] <= p[1]) && r[0] >= 0.0 && r[3] < 0.2);
        }
    }
}
