//! The `train videogen` loop, step for step the authors' `ActionDepthCannyWMTrainer.train`:
//! condition dropout (per batch as released, per sample as an option) → latents (memory frames
//! encoded one by one, the future chunk as a clip; pixels for `codec = "pixel"`) → conditions
//! resized to the latent grid (memory bilinear, future trilinear) → memory frames partly noised
//! (`noise_to_first_frame`), σ from the training table shared by a sample's views → velocity
//! MSE on future frames → AdamW (β 0.9/0.95, wd 5e-5) at a constant LR after a linear warm-up,
//! global-norm clipping. Batches are prepared ahead by worker threads and depend only on
//! (seed, step), so a resumed run draws exactly the batches of the uninterrupted one.
//! Validation: the first chunk of each held-out episode generated from its first frame (as
//! `infer videogen` does), PSNR/SSIM against the true frames, and a side-by-side video.
//!
//! Deviations: the released 8-bit AdamW (bitsandbytes) is a full-precision AdamW here; the
//! warm-up is `lr·(t+1)/warmup` (torch's `constant_with_warmup` starts from 0 at step 0).

use super::config::{Prediction, VideogenConfig};
use super::data::{Batch, episodes, train_batch};
use super::dropout::{DropoutRates, Kept, apply, draw_batch};
use super::objective::{SigmaBuckets, degrade_reference, masked_mse_rows, memory_ratios, noisy_and_target};
pub use super::validate::validate;
use crate::checkpoint::{self, RunState};
use crate::error::TrainError;
use crate::optim::{AdamW, AdamWConfig, Group, Schedule};
use crate::run::rng_for;
use burn::module::AutodiffModule;
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;
use data::vgep::COND_CHANNELS;
use models::diffusion::FlowMatch;
use models::nn::staged::{Plain, Staged};
use models::vae::codec::Codec;
use models::videogen::checkpoint::DitRunner;
use models::videogen::generate::{Generator, latent_conditions, reference_frame};
use models::videogen::import::Reinit;
use models::videogen::model::{CosmosMvConfig, CosmosMvDit};
use models::videogen::spec::{read_prompt, write_prompt};
use rand::Rng;
use rand_distr::Distribution;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, serde::Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    Start {
        first_step: u64,
        steps: u64,
        train_episodes: usize,
        val_episodes: usize,
        parameters: usize,
    },
    Log {
        msg: String,
    },
    /// `loss_by_sigma`: the mean loss of the samples in each of 8 σ buckets over (0, 1] since
    /// the last logged step (null where none fell).
    Step {
        step: u64,
        loss: f64,
        lr: f64,
        grad_norm: f64,
        samples_per_s: f64,
        loss_by_sigma: Vec<Option<f64>>,
    },
    Eval {
        step: u64,
        psnr: f64,
        ssim: f64,
        video: PathBuf,
    },
    Checkpoint {
        step: u64,
        dir: PathBuf,
    },
}

/// The DiT configuration of `cfg`, checked against the codec's latent channels.
pub fn model_config(cfg: &VideogenConfig, latent_channels: usize) -> Result<CosmosMvConfig, TrainError> {
    Ok(models::videogen::spec::model_config(&cfg.model, cfg.data.n_previous, latent_channels)?)
}

/// The codec of `cfg` (`pixel`, or `wan` from the `model.vae` folder).
pub fn codec<B: Backend>(cfg: &VideogenConfig, device: &B::Device) -> Result<Codec<B>, TrainError> {
    Ok(models::videogen::spec::codec(&cfg.model, cfg.data.sample_size, device)?)
}

/// The constant prompt embedding `[1, L, text_dim]`: `model.prompt` (tensor `prompt`) or a
/// seeded N(0, 1) constant.
pub fn prompt(cfg: &VideogenConfig, text_dim: usize) -> Result<(Vec<usize>, Vec<f32>), TrainError> {
    if cfg.model.prompt.is_empty() {
        let mut rng = rng_for(cfg.run.seed, 0x7e47);
        let n = cfg.model.prompt_tokens.max(1);
        return Ok((
            vec![1, n, text_dim],
            (0..n * text_dim).map(|_| rand_distr::StandardNormal.sample(&mut rng)).collect(),
        ));
    }
    Ok(read_prompt(Path::new(&cfg.model.prompt), text_dim)?)
}

pub fn dropout_rates(cfg: &VideogenConfig) -> DropoutRates {
    let c = &cfg.conditions;
    DropoutRates {
        depth: c.depth_dropout,
        canny: c.canny_dropout,
        all: c.all_dropout,
        traj: c.traj_dropout,
        rays: c.rays_dropout,
    }
}

const CHANNELS: [(std::ops::Range<usize>, fn(&Kept) -> bool); 4] =
    [(0..3, |k| k.traj), (3..9, |k| k.rays), (9..12, |k| k.depth), (12..15, |k| k.canny)];

/// The loss of one batch (differentiable in the DiT) and, per sample, (σ, its loss). Take the
/// gradients with [`BatchLoss::grads`]: with gradient checkpointing `loss.backward()` alone
/// reaches only the output head.
pub struct BatchLoss<B: AutodiffBackend> {
    pub loss: Tensor<B, 1>,
    pub by_sigma: Vec<(f64, f64)>,
    /// The blocks to recompute after `loss.backward()` (empty without gradient checkpointing).
    pub staged: Staged<B>,
}

impl<B: AutodiffBackend> BatchLoss<B> {
    /// The gradients of `loss / div` for `dit`'s parameters (the checkpointed blocks included).
    pub fn grads(self, dit: &CosmosMvDit<B>, div: f64) -> GradientsParams {
        let loss = if div != 1.0 { self.loss.div_scalar(div) } else { self.loss };
        let mut g = loss.backward();
        self.staged.backward(dit, &mut g);
        GradientsParams::from_grads(g, dit)
    }
}

/// The released loss of one batch (differentiable in the DiT).
pub fn batch_loss<B: AutodiffBackend>(
    m: &CosmosMvConfig,
    dit: &CosmosMvDit<B>,
    codec: &Codec<B::InnerBackend>,
    prompt: &Tensor<B::InnerBackend, 3>,
    b: &Batch,
    cfg: &VideogenConfig,
    rng: &mut impl Rng,
) -> BatchLoss<B> {
    let dev = prompt.device();
    let (v, np) = (cfg.model.views, cfg.data.n_previous);
    let rows = b.samples * v;
    let video = Tensor::<B::InnerBackend, 1>::from_floats(b.video.as_slice(), &dev).reshape([rows, 3, b.t, b.h, b.w]);
    let lat = codec.encode(video, np, true);
    let [_, c, t, lh, lw] = lat.dims();
    // Dropout on the pixel-space conditions, then resize to the latent grid.
    let kept = draw_batch(&dropout_rates(cfg), b.samples, cfg.conditions.per_sample_dropout, rng);
    let mut cond = b.cond.clone();
    let per_row = COND_CHANNELS * b.t * b.h * b.w;
    for r in 0..rows {
        apply(&mut cond[r * per_row..(r + 1) * per_row], &kept[r / v], &CHANNELS, b.t * b.h * b.w);
    }
    let cond = latent_conditions(cond, rows, (b.t, b.h, b.w), np, t - np, (lh, lw));
    let cond =
        Tensor::<B::InnerBackend, 1>::from_floats(cond.as_slice(), &dev).reshape([rows, COND_CHANNELS, t, lh, lw]);
    let fm = FlowMatch::cosmos();
    let sigma: Vec<f64> = (0..b.samples).map(|_| fm.train_sigma(rng.r#gen::<f64>())).collect();
    let ratios: Vec<Vec<f64>> =
        (0..rows).map(|_| memory_ratios(np, cfg.conditions.noise_to_first_frame, rng)).collect();
    let noise: Vec<f32> = (0..rows * c * t * lh * lw).map(|_| rand_distr::StandardNormal.sample(rng)).collect();
    let noise = Tensor::<B::InnerBackend, 1>::from_floats(noise.as_slice(), &dev).reshape([rows, c, t, lh, lw]);
    let x0 = lat.clone();
    let reference = reference_frame(&lat, &cfg.model, np).map(|r| {
        let r =
            if cfg.model.reference_jitter > 0.0 { degrade_reference(r, cfg.model.reference_jitter, rng) } else { r };
        r.expand([rows, c, t, lh, lw])
    });
    let (noisy, target) = noisy_and_target(lat, noise, &sigma, v, &ratios);
    let mask_f: Vec<f32> = (0..t).map(|k| if k < np { 1.0 } else { 0.0 }).collect();
    let mask = Tensor::<B::InnerBackend, 1>::from_floats(mask_f.as_slice(), &dev)
        .reshape([1, 1, t, 1, 1])
        .expand([rows, 1, t, lh, lw]);
    // Network timestep: σ on future frames (RF t = σ in training), σ_cond's t on memory frames.
    let tc = FlowMatch::model_t(fm.sigma_cond) as f32;
    let tv: Vec<f32> = (0..rows)
        .flat_map(|r| (0..t).map(|k| if k < np { tc } else { sigma[r / v] as f32 }).collect::<Vec<_>>())
        .collect();
    let tt = Tensor::<B::InnerBackend, 1>::from_floats(tv.as_slice(), &dev).reshape([rows, t]);
    let text = prompt.clone().expand([b.samples, prompt.dims()[1], prompt.dims()[2]]);
    let pad = Tensor::<B::InnerBackend, 4>::zeros([1, 1, lh, lw], &dev);
    let x =
        Tensor::<B, 5>::from_inner(Tensor::cat([vec![noisy, cond], reference.iter().cloned().collect()].concat(), 1));
    // Gradient checkpointing: the blocks run untracked and are recomputed in `BatchLoss::grads`.
    let mut staged = Staged::<B>::default();
    let blocks: &mut dyn DitRunner<B> = if cfg.model.gradient_checkpointing { &mut staged } else { &mut Plain };
    let (pred, _) = dit.forward_with(
        m,
        x,
        Tensor::from_inner(mask),
        Tensor::from_inner(tt),
        Tensor::from_inner(text),
        Some(Tensor::from_inner(pad)),
        v,
        Some(30.0),
        blocks,
    );
    // x0 prediction: the loss is the x0 MSE (uniform over σ).
    let target = match (cfg.model.prediction, reference) {
        (Prediction::Velocity, _) => target,
        (Prediction::Residual, Some(r)) => x0 - r,
        _ => x0,
    };
    let per_row = masked_mse_rows(pred, Tensor::from_inner(target), &mask_f);
    let rows_v: Vec<f32> = per_row.clone().inner().into_data().convert::<f32>().into_vec().expect("f32 losses");
    let by_sigma = (0..b.samples)
        .map(|s| (sigma[s], rows_v[s * v..(s + 1) * v].iter().map(|x| *x as f64).sum::<f64>() / v as f64))
        .collect();
    BatchLoss { loss: per_row.mean(), by_sigma, staged }
}

/// Build the DiT (random init, or `model.init` loaded strictly / with the GE-Sim patch
/// re-initialisation when `model.reinit_patch_embed`).
pub fn build<B: Backend>(
    cfg: &VideogenConfig,
    m: &CosmosMvConfig,
    device: &B::Device,
    on: &mut dyn FnMut(&Event),
) -> Result<CosmosMvDit<B>, TrainError> {
    let mut dit = models::nn::init_seeded(device, cfg.run.seed, || m.init::<B>(device));
    if cfg.model.prediction == Prediction::Residual && cfg.model.init.is_empty() {
        // Zero output projection (DiT's adaLN-Zero practice): a residual head starts as an exact
        // copy of the memory frame instead of copy + random noise.
        let w = dit.proj_out.weight.val();
        dit.proj_out.weight = burn::module::Param::from_tensor(w.zeros_like());
        dit.proj_out.bias = dit.proj_out.bias.take().map(|b| burn::module::Param::from_tensor(b.val().zeros_like()));
    }
    if !cfg.model.init.is_empty() {
        let p = Path::new(&cfg.model.init);
        if p.extension().is_some_and(|e| e == "bpk") {
            models::import::load_burnpack(&mut dit, p)?;
        } else {
            let r = dit.load_checkpoint(
                m,
                p,
                if cfg.model.reinit_patch_embed { Reinit::PatchEmbed } else { Reinit::Strict },
            )?;
            for (k, s) in r.reinitialised {
                on(&Event::Log {
                    msg: format!(
                        "{}: `{k}` has shape {s:?} there; re-initialised (model.reinit_patch_embed)",
                        p.display()
                    ),
                });
            }
        }
    }
    Ok(dit)
}

/// The trained DiT and, with `optim.ema_decay > 0`, the moving average of its weights.
pub struct TrainOutput<B: AutodiffBackend> {
    pub dit: CosmosMvDit<B>,
    pub ema: Option<CosmosMvDit<B::InnerBackend>>,
}

impl<B: AutodiffBackend> TrainOutput<B> {
    /// The weights generation uses: the EMA when kept, else the last iterate.
    pub fn sampling(&self) -> CosmosMvDit<B::InnerBackend> {
        self.ema.clone().unwrap_or_else(|| self.dit.valid())
    }
}

/// The EMA weights of a checkpoint folder (`ema.bpk`).
pub use models::videogen::load::EMA_FILE;

/// Run (or resume) training into `run_dir`; `stop_after` ends early after that many steps.
pub fn train<B: AutodiffBackend>(
    cfg: &VideogenConfig,
    resolved: &str,
    run_dir: &Path,
    resume: bool,
    stop_after: Option<u64>,
    device: &B::Device,
    on: &mut dyn FnMut(&Event),
) -> Result<TrainOutput<B>, TrainError> {
    std::fs::create_dir_all(run_dir.join("samples")).map_err(|e| data::DataError::io(run_dir, e))?;
    let (tr, val) = episodes(cfg)?;
    if tr.is_empty() {
        return Err(TrainError::Config("no training episodes in data.roots".into()));
    }
    let codec = codec::<B::InnerBackend>(cfg, device)?;
    let m = model_config(cfg, codec.channels())?;
    let f = codec.spatial_factor() * m.embed.patch[1];
    if !cfg.data.sample_size[0].is_multiple_of(f) || !cfg.data.sample_size[1].is_multiple_of(f) {
        return Err(TrainError::Config(format!(
            "data.sample_size {:?} must be divisible by {f} (codec × patch)",
            cfg.data.sample_size
        )));
    }
    let mut dit = build::<B>(cfg, &m, device, on)?;
    let (ps, pv) = prompt(cfg, m.block.text_dim)?;
    write_prompt(&run_dir.join("prompt.safetensors"), &ps, &pv)?;
    let prompt_t = Tensor::<B::InnerBackend, 1>::from_floats(pv.as_slice(), device).reshape([ps[0], ps[1], ps[2]]);
    let o = &cfg.optim;
    let mut opt = AdamW::<B>::new(AdamWConfig {
        betas: o.betas,
        eps: o.eps,
        weight_decay: o.weight_decay,
        clip_grad_norm: o.clip_grad_norm,
        groups: vec![Group { prefix: String::new(), lr: o.lr, frozen: false }],
    });
    let mut step = 0u64;
    let mut ema = (o.ema_decay > 0.0).then(|| dit.valid());
    if resume && let Some(dir) = checkpoint::latest(run_dir) {
        step = checkpoint::load(&dir, &mut dit, &mut opt, device)?.step;
        if let Some(e) = ema.as_mut() {
            let p = dir.join(EMA_FILE);
            *e = dit.valid();
            if p.is_file() {
                models::import::load_burnpack(e, &p)?;
            } else {
                on(&Event::Log {
                    msg: format!(
                        "{}: no EMA weights in this checkpoint; the average restarts from its weights",
                        dir.display()
                    ),
                });
            }
        }
    }
    if o.bf16 {
        on(&Event::Log {
            msg: "optim.bf16: burn has no autocast; this run computes in f32 (see README, videogen)".into(),
        });
    }
    let total = cfg.run.steps as u64;
    // After the warm-up: a cosine from lr to optim.min_lr, constant (released) without one.
    let sched = Schedule { total, warmup: o.warmup_steps as u64, min_lr: o.min_lr.unwrap_or(o.lr) };
    let end = stop_after.map_or(total, |n| (step + n).min(total));
    let when = cfg.run.cadence(end);
    on(&Event::Start {
        first_step: step,
        steps: total,
        train_episodes: tr.len(),
        val_episodes: val.len(),
        parameters: dit.num_params(),
    });
    let accum = cfg.run.accum_steps.max(1) as u64;
    let world = crate::dist::world();
    world.validate(accum as usize)?;
    let group = crate::dist::join::<B::InnerBackend>()?;
    if let Some(g) = &group {
        g.check_same_start(step, crate::dist::checksum(&dit.valid()))?;
    }
    let c = cfg.clone();
    let mut rx = crate::run::prefetch(cfg.data.workers, world.batch_keys(step, end, accum), move |k| {
        train_batch(&tr, &c, &mut rng_for(c.run.seed, k))
    });
    // Rank 0 alone writes the run's files.
    let mut log = if world.is_main() { Some(crate::run::MetricsLog::open(run_dir)?) } else { None };
    let mut buckets = SigmaBuckets::default();
    let state = |step: u64| RunState {
        step,
        seed: cfg.run.seed,
        git_revision: data::config::git_revision(),
        config: resolved.to_string(),
        world_size: world.size,
    };
    while step < end {
        let t0 = std::time::Instant::now();
        // `accum_steps` micro-batches per optimizer step (batch k = step·accum + micro), each
        // loss divided by their count: the update of one batch of accum × batch_size samples.
        // Across processes each rank takes the micro-batches it owns and the sums are reduced.
        let mut acc = burn::optim::GradientsAccumulator::<CosmosMvDit<B>>::new();
        let (mut value, mut samples) = (0.0, 0);
        for micro in (0..accum).filter(|&m| world.owns(m)) {
            let k = step * accum + micro;
            let b = rx.next().ok_or_else(|| TrainError::Config("data worker stopped".into()))??;
            let mut rng = rng_for(cfg.run.seed ^ 0x5eed, k);
            let mut bl = batch_loss::<B>(&m, &dit, &codec, &prompt_t, &b, cfg, &mut rng);
            for (s, l) in std::mem::take(&mut bl.by_sigma) {
                buckets.add(s, l);
            }
            let v = bl.loss.clone().into_scalar().elem::<f64>() / accum as f64;
            if !v.is_finite() && group.is_none() {
                return Err(TrainError::NonFinite { step, value: v });
            }
            value += v;
            samples += b.samples;
            acc.accumulate(&dit, bl.grads(&dit, accum as f64));
        }
        let mut grads = acc.grads();
        if let Some(g) = &group {
            let (summed, s) = crate::dist::all_reduce_grads(g, &dit, grads, &[value, samples as f64], device, step)?;
            (grads, value, samples) = (summed, s[0], s[1] as usize);
            if !value.is_finite() {
                return Err(TrainError::NonFinite { step, value });
            }
        }
        let (d, norm) = opt.step(&sched, dit, grads);
        dit = d;
        if let Some(e) = ema.take() {
            ema = Some(crate::ema::update(e, &dit.valid(), crate::ema::decay_at(o.ema_decay, step)));
        }
        step += 1;
        let logged = when.logs(step);
        let loss_by_sigma = if logged { buckets.take() } else { vec![] };
        let ev = Event::Step {
            step,
            loss: value,
            lr: sched.lr(o.lr, step - 1),
            grad_norm: norm,
            samples_per_s: samples as f64 / t0.elapsed().as_secs_f64(),
            loss_by_sigma,
        };
        if let Some(log) = log.as_mut().filter(|_| logged) {
            log.write(&ev)?;
        }
        on(&ev);
        if let Some(log) = log.as_mut().filter(|_| when.evaluates(step) && !val.is_empty()) {
            let inner = ema.clone().unwrap_or_else(|| dit.valid());
            let g = Generator { cfg: &m, dit: &inner, codec: &codec, prompt: prompt_t.clone(), model: &cfg.model };
            let video = run_dir.join("samples").join(format!("step_{step:07}.mp4"));
            let (psnr, ssim) = validate(&g, &val, cfg, &video)?;
            let ev = Event::Eval { step, psnr, ssim, video };
            log.write(&ev)?;
            on(&ev);
        }
        if when.checkpoints(step) && world.is_main() {
            let dir = checkpoint::save_with(run_dir, &dit, &opt, &state(step), |tmp| match &ema {
                Some(e) => Ok(models::import::save_burnpack(e, &tmp.join(EMA_FILE))?),
                None => Ok(()),
            })?;
            on(&Event::Checkpoint { step, dir });
        }
    }
    if let Some(g) = group {
        g.finish();
    }
    Ok(TrainOutput { dit, ema })
}
