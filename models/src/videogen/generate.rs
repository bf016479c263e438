//! Long-episode generation, chunk by chunk, as the authors' `infer_action_depth_canny_cosmos2`:
//! - the condition timeline is `[0]·(n_prev − 1) + [0 … N − 1]` (N + n_prev − 1 frames), depth
//!   normalised over the whole episode and all views;
//! - chunk 0: the memory is the first frame repeated `n_prev` times with conditions at timeline
//!   0 … n_prev − 1, the future frames 1 … chunk;
//! - chunk k > 0: the memory is `n_prev` generated frames at ⌊linspace(0, G − 1, n_prev)⌋ of the
//!   G generated so far; their conditions are those of the frames they show (timeline index
//!   plus n_prev). The released script takes timeline index = generated index, i.e. conditions four
//!   frames earlier than the frames they accompany: `off_by_four` reproduces that. The future
//!   conditions are timeline [n_prev + chunk·k, n_prev + chunk·(k + 1)), the last chunk padded
//!   by repeating the last condition frame and the surplus frames dropped;
//! - memory frames are encoded one by one (clean), N Euler steps (6), no guidance.

use super::model::{CosmosMvConfig, CosmosMvDit};
use super::spec::{Prediction, Reference, VideoModel};
use crate::diffusion::{FlowMatch, sampler};
use crate::vae::codec::Codec;
use burn::prelude::*;
use data::conditions::resize_conditions;
use data::vgep::{COND_CHANNELS, Crop, Enabled, Episode, depth_range, views_frame, window};
use rand::SeedableRng;
use rand_distr::Distribution;

#[derive(Clone, Debug)]
pub struct GenOptions {
    pub size: (usize, usize),
    pub chunk: usize,
    pub n_prev: usize,
    pub steps: usize,
    pub on: Enabled,
    pub off_by_four: bool,
    /// Stop after this many frames (first frame included).
    pub max_frames: Option<usize>,
    /// Normalise depth over each chunk's own frames (memory + future, all views), as training
    /// normalises over each sample's, instead of over the whole episode (released inference).
    pub window_depth_range: bool,
    pub seed: u64,
}

/// The network, its codec and the constant prompt, on one backend.
pub struct Generator<'a, B: Backend> {
    pub cfg: &'a CosmosMvConfig,
    pub dit: &'a CosmosMvDit<B>,
    pub codec: &'a Codec<B>,
    /// `[1, L, text_dim]`.
    pub prompt: Tensor<B, 3>,
    /// The run's model section (output head, the `residual` head's reference frame).
    pub model: &'a VideoModel,
}

/// Memory positions among `g` generated frames: ⌊linspace(0, g − 1, n)⌋.
pub fn memory_positions(g: usize, n: usize) -> Vec<usize> {
    (0..n).map(|k| if n == 1 { 0 } else { ((g - 1) as f64 * k as f64 / (n - 1) as f64).floor() as usize }).collect()
}

/// The latent-resolution conditions `[V, 15, n_mem + F', h, w]` of pixel-space conditions
/// `[V, 15, n_mem + chunk, H, W]` (memory frames bilinear, future trilinear).
pub fn latent_conditions(
    cond: Vec<f32>,
    rows: usize,
    (t, h, w): (usize, usize, usize),
    n_mem: usize,
    lf: usize,
    (lh, lw): (usize, usize),
) -> Vec<f32> {
    if t == n_mem + lf && (h, w) == (lh, lw) {
        return cond;
    }
    resize_conditions(&cond, [rows, COND_CHANNELS, 1, t, h, w], n_mem, lf, lh, lw).0
}

impl<B: Backend> Generator<'_, B> {
    /// One chunk: `mem` pixel frames `[V, 3, n_prev, H, W]`, pixel conditions `[V, 15, n_prev +
    /// chunk, H, W]`; returns the future frames `[V, 3, chunk', H, W]` in [−1, 1].
    pub fn chunk(
        &self,
        mem: Tensor<B, 5>,
        cond: Vec<f32>,
        chunk: usize,
        steps: usize,
        rng: &mut impl rand::Rng,
    ) -> Tensor<B, 5> {
        let dev = mem.device();
        let [v, _, n_prev, h, w] = mem.dims();
        let f = self.codec.spatial_factor();
        let (lh, lw) = (h / f, w / f);
        let lf = self.codec.latent_frames(chunk);
        let mem_lat = self.codec.encode(mem, n_prev, false);
        let reference = reference_frame(&mem_lat, self.model, n_prev).map(|r| {
            let [_, c, _, h, w] = r.dims();
            r.expand([v, c, n_prev + self.codec.latent_frames(chunk), h, w])
        });
        let c = self.codec.channels();
        let t = n_prev + lf;
        let cl = latent_conditions(cond, v, (n_prev + chunk, h, w), n_prev, lf, (lh, lw));
        let cond_t = Tensor::<B, 1>::from_floats(cl.as_slice(), &dev).reshape([v, COND_CHANNELS, t, lh, lw]);
        let normal = rand_distr::StandardNormal;
        let eps: Vec<f32> = (0..v * c * t * lh * lw).map(|_| normal.sample(rng)).collect();
        let eps = Tensor::<B, 1>::from_floats(eps.as_slice(), &dev).reshape([v, c, t, lh, lw]);
        let mask_f: Vec<f32> = (0..t).map(|k| if k < n_prev { 1.0 } else { 0.0 }).collect();
        let mask =
            Tensor::<B, 1>::from_floats(mask_f.as_slice(), &dev).reshape([1, 1, t, 1, 1]).expand([v, 1, t, lh, lw]);
        let text = self.prompt.clone();
        let pad = Tensor::<B, 4>::zeros([1, 1, lh, lw], &dev);
        let fm = FlowMatch::cosmos();
        let out = sampler::sample(&fm, steps, eps, &mem_lat, |inp, tt| {
            let tv: Vec<f32> = (0..v).flat_map(|_| tt.iter().map(|x| *x as f32)).collect();
            let tt = Tensor::<B, 1>::from_floats(tv.as_slice(), &dev).reshape([v, t]);
            let x = Tensor::cat([vec![inp.clone(), cond_t.clone()], reference.iter().cloned().collect()].concat(), 1);
            let out = self
                .dit
                .forward(self.cfg, x, mask.clone(), tt.clone(), text.clone(), Some(pad.clone()), v, Some(30.0))
                .0;
            // The velocity whose x0 = (1 − t)·x − t·v is the prediction: v = (x_t − x̂0)/t.
            let tt = || tt.clone().reshape([v, 1, t, 1, 1]);
            match (self.model.prediction, &reference) {
                (Prediction::Velocity, _) => out,
                (Prediction::Residual, Some(r)) => (inp - out - r.clone()) / tt(),
                _ => (inp - out) / tt(),
            }
        });
        self.codec.decode(out.narrow(2, n_prev, lf)).narrow(2, 0, chunk)
    }

    /// Generate an episode: frames `[3 views][N]`, planar `3 × H × W` in [−1, 1] (frame 0 is the
    /// episode's first frame); `progress(done, total)` after each chunk.
    pub fn episode(
        &self,
        ep: &Episode,
        o: &GenOptions,
        progress: &mut dyn FnMut(usize, usize),
    ) -> data::Result<Vec<[Vec<f32>; 3]>> {
        let (h, w) = o.size;
        let n = o.max_frames.map_or(ep.n, |m| m.min(ep.n)).max(1);
        let np = o.n_prev;
        let timeline: Vec<usize> = std::iter::repeat_n(0, np - 1).chain(0..n).collect();
        let crops: [Crop; 3] = std::array::from_fn(|v| Crop::full(&ep.intrinsics[v]));
        let range = if o.on.depth && !o.window_depth_range {
            Some(depth_range(ep, &(0..n).collect::<Vec<_>>())?)
        } else {
            None
        };
        let dev = self.prompt.device();
        let first = window(
            ep,
            &[0],
            &crops,
            (h, w),
            Enabled { traj: false, rays: false, depth: false, canny: false },
            &[0],
            None,
        )?;
        let plane = h * w;
        let frame_of = |buf: &[f32], t: usize, f: usize| views_frame(buf, t, plane, f);
        let mut frames: Vec<[Vec<f32>; 3]> = vec![frame_of(&first.video, 1, 0)];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(o.seed);
        let chunks = (n - 1).div_ceil(o.chunk);
        for k in 0..chunks {
            // Memory frames (pixels) and their timeline indices.
            let (mem, mem_tl): (Vec<[Vec<f32>; 3]>, Vec<usize>) = if k == 0 {
                (vec![frames[0].clone(); np], (0..np).collect())
            } else {
                let pos = memory_positions(frames.len() - 1, np);
                (
                    pos.iter().map(|&p| frames[p + 1].clone()).collect(),
                    pos.iter().map(|&p| if o.off_by_four { p } else { p + np }).collect(),
                )
            };
            let fut_tl: Vec<usize> = (0..o.chunk).map(|j| (np + o.chunk * k + j).min(timeline.len() - 1)).collect();
            let idx: Vec<usize> = mem_tl.iter().chain(&fut_tl).map(|&c| timeline[c.min(timeline.len() - 1)]).collect();
            let win = window(ep, &idx, &crops, (h, w), o.on, &[], range)?;
            let mut mv = vec![0f32; 3 * 3 * np * plane];
            for (f, m) in mem.iter().enumerate() {
                for (v, view) in m.iter().enumerate() {
                    for c in 0..3 {
                        let dst = ((v * 3 + c) * np + f) * plane;
                        mv[dst..dst + plane].copy_from_slice(&view[c * plane..(c + 1) * plane]);
                    }
                }
            }
            let mem_t = Tensor::<B, 1>::from_floats(mv.as_slice(), &dev).reshape([3, 3, np, h, w]);
            let fut = self.chunk(mem_t, win.cond, o.chunk, o.steps, &mut rng);
            let vals: Vec<f32> = fut.into_data().convert::<f32>().into_vec().expect("the tensor holds f32");
            for f in 0..o.chunk {
                if frames.len() < n {
                    frames.push(frame_of(&vals, o.chunk, f));
                }
            }
            progress(k + 1, chunks);
        }
        Ok(frames)
    }
}

/// The reference of a `residual` head `[BV, C, 1, h, w]` (None for the other heads): the first
/// or the last of the `n_prev` memory frames of `lat` (`model.reference`). With the first, copy
/// errors cannot compound in long generation (it is always the episode's first generated frame);
/// with the last (the frame before the chunk), `reference_jitter` teaches the model to correct
/// them. The first of the two tried without jitter: colours drifted darker over 30 chunks.
pub fn reference_frame<B: Backend>(lat: &Tensor<B, 5>, m: &VideoModel, n_prev: usize) -> Option<Tensor<B, 5>> {
    (m.prediction == Prediction::Residual)
        .then(|| lat.clone().narrow(2, if m.reference == Reference::Last { n_prev - 1 } else { 0 }, 1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_spreads_over_the_generated_frames() {
        assert_eq!(memory_positions(25, 4), vec![0, 8, 16, 24]);
        assert_eq!(memory_positions(50, 4), vec![0, 16, 32, 49]);
        assert_eq!(memory_positions(1, 4), vec![0, 0, 0, 0]);
    }
}
