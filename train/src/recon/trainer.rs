//! The `train recon` loop: batches prepared ahead by worker threads, forward/backward per
//! micro-batch with the loss divided by the accumulation count, one AdamW step per
//! accumulated batch (two parameter groups, optional global-norm clip, cosine schedule),
//! `metrics.jsonl`, held-out evaluation, atomic checkpoints and exact resume.

use super::config::ReconConfig;
use super::data::{AugConfig, Mixture, Source, load_sample, train_batch};
use super::eval::{Accumulator, EvalMetrics};
use super::gt::Batch;
use super::loss::{LossKind, Predictions, Targets, objective};
use crate::checkpoint::{self, RunState};
pub use crate::error::TrainError;
use crate::optim::{AdamW, AdamWConfig, Group, Schedule};
use crate::run::rng_for;
use burn::module::AutodiffModule;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::prelude::*;
use burn::tensor::TensorData;
use burn::tensor::backend::AutodiffBackend;
use data::frames::Variant;
use models::vggt::{Vggt, VggtConfig};
use std::path::{Path, PathBuf};

/// What the loop reports (the binary turns these into a progress bar and log lines).
#[derive(Clone, Debug, serde::Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    Start { first_step: u64, steps: u64, train_samples: usize },
    Step { step: u64, lr_heads: f64, lr_backbone: f64, grad_norm: f64, samples_per_s: f64, terms: Vec<(String, f64)> },
    Eval { step: u64, set: String, metrics: EvalMetrics },
    Checkpoint { step: u64, dir: PathBuf },
}

fn sources(roots: &[String], variant: Variant) -> Result<Vec<Source>, TrainError> {
    roots.iter().map(|r| Source::open(Path::new(r), variant).map_err(TrainError::from)).collect()
}

/// Build the model of `cfg.model` (random or from `init`).
pub fn build_model<B: Backend>(cfg: &ReconConfig, device: &B::Device) -> Result<Vggt<B>, TrainError> {
    let mc = VggtConfig::preset(&cfg.model.preset).ok_or_else(|| {
        TrainError::Config(format!("model.preset must be vggt_1b, mid or tiny, not `{}`", cfg.model.preset))
    })?;
    // Seeded random init, materialised at once under the process-wide seeding lock.
    let mut m = models::nn::init_seeded(device, cfg.run.seed, || mc.init::<B>(device));
    if !cfg.model.init.is_empty() {
        m.load_checkpoint(Path::new(&cfg.model.init))?;
    }
    // Before any clone: lazily initialised parameters would otherwise differ between clones.
    models::nn::materialize(&m);
    Ok(m)
}

pub fn optimizer<B: AutodiffBackend>(cfg: &ReconConfig) -> AdamW<B> {
    let o = &cfg.optim;
    AdamW::new(AdamWConfig {
        betas: o.betas,
        eps: o.eps,
        weight_decay: o.weight_decay,
        clip_grad_norm: o.clip_grad_norm,
        groups: vec![
            Group { prefix: "aggregator".into(), lr: o.lr_backbone, frozen: cfg.model.frozen_backbone },
            Group { prefix: String::new(), lr: o.lr_heads, frozen: false },
        ],
    })
}

/// Images `[B, S, 3, H, W]` of a batch.
pub fn images<B: Backend>(b: &Batch, device: &B::Device) -> Tensor<B, 5> {
    Tensor::from_data(TensorData::new(b.images.clone(), [b.b, b.s, 3, b.h, b.w]), device)
}

/// The GT normalisation the configured loss expects.
pub fn prepare(mut b: Batch, cfg: &ReconConfig) -> Batch {
    b.normalize(cfg.loss.kind == LossKind::Vggt && cfg.loss.vggt_scale_by_points);
    b
}

/// Wall time of the phases of one micro-step (`train bench --what recon-step` prints them).
#[derive(Clone, Copy, Debug, Default)]
pub struct StepPhases {
    pub forward: std::time::Duration,
    /// Targets, the objective and the logged term values.
    pub loss: std::time::Duration,
    /// The backward, checkpoint recomputation included, and the gradients' collection.
    pub backward: std::time::Duration,
}

/// Forward + loss + backward of one micro-batch; returns the gradients and the loss terms.
pub fn micro_step<B: AutodiffBackend>(
    model: &Vggt<B>,
    batch: &Batch,
    cfg: &ReconConfig,
    device: &B::Device,
) -> Result<(GradientsParams, Vec<(String, f64)>), TrainError> {
    micro_step_timed(model, batch, cfg, device).map(|(g, t, _)| (g, t))
}

/// [`micro_step`] with the wall time of its phases (the backends run eagerly on the CPU; on a
/// GPU backend a phase ends when its work is queued, not done).
pub fn micro_step_timed<B: AutodiffBackend>(
    model: &Vggt<B>,
    batch: &Batch,
    cfg: &ReconConfig,
    device: &B::Device,
) -> Result<(GradientsParams, Vec<(String, f64)>, StepPhases), TrainError> {
    let t0 = std::time::Instant::now();
    // The parameters are fresh leaves after each optimizer step: join their graphs while they
    // are one node each (`graph_join`; with corner slices, tiny tch recon step 159 → 148 ms). Kept
    // to the backward.
    let _joined = crate::graph_join::join_parameters(model);
    let x = images::<B>(batch, device);
    // Gradient checkpointing: the blocks run untracked and are recomputed after the loss's
    // backward (`staged.backward` below); plain runs record nothing in it.
    let mut staged = models::nn::staged::Staged::<B>::default();
    let mut plain = models::nn::staged::Plain;
    let blocks: &mut dyn models::nn::staged::Runner<B> =
        if cfg.model.gradient_checkpointing { &mut staged } else { &mut plain };
    let out = if cfg.optim.bf16 {
        // A bf16 copy derived from the f32 parameters: the backward reaches the f32 masters.
        let bf = burn::tensor::FloatDType::BF16;
        model.clone().cast(bf).forward_with(x.cast(bf), blocks)
    } else {
        model.forward_with(x, blocks)
    };
    let mut p = Predictions::from_output(out)
        .ok_or_else(|| TrainError::Config("the model needs its camera, depth and point heads".into()))?;
    if cfg.optim.bf16 {
        let f = burn::tensor::FloatDType::F32;
        p = Predictions {
            pose_enc_list: p.pose_enc_list.into_iter().map(|t| t.cast(f)).collect(),
            depth: p.depth.cast(f),
            depth_conf: p.depth_conf.cast(f),
            world_points: p.world_points.cast(f),
            world_points_conf: p.world_points_conf.cast(f),
        };
    }
    let t1 = std::time::Instant::now();
    let t = Targets::<B>::from_batch(batch, device);
    let l = objective(&p, &t, &cfg.loss);
    let terms: Vec<(String, f64)> = l.values().into_iter().map(|(n, v)| (n.to_string(), v)).collect();
    let t2 = std::time::Instant::now();
    let mut grads = (l.objective / cfg.run.accum_steps as f64).backward();
    staged.backward(model, &mut grads);
    // Gradients land on the f32 parameters of `model` (the bf16 copy is derived from them).
    let grads = GradientsParams::from_grads(grads, model);
    let phases = StepPhases { forward: t1 - t0, loss: t2 - t1, backward: t2.elapsed() };
    Ok((grads, terms, phases))
}

/// Gradients of the micro-batches `batches` (each loss divided by the accumulation count),
/// summed on `devices[0]`, and the mean loss terms. With several devices, rounds of
/// `devices.len()` micro-batches run in parallel threads on forks of the model.
pub fn accumulated_grads<B: AutodiffBackend>(
    model: &Vggt<B>,
    batches: Vec<Batch>,
    cfg: &ReconConfig,
    devices: &[B::Device],
) -> Result<(GradientsParams, Vec<(String, f64)>), TrainError> {
    let main = &devices[0];
    let n = batches.len() as f64;
    let mut results: Vec<(GradientsParams, Vec<(String, f64)>)> = vec![];
    if devices.len() <= 1 {
        for b in &batches {
            results.push(micro_step(model, b, cfg, main)?);
        }
    } else {
        for round in batches.chunks(devices.len()) {
            let outs: Vec<Result<(GradientsParams, Vec<(String, f64)>), TrainError>> = std::thread::scope(|s| {
                let hs: Vec<_> = round
                    .iter()
                    .zip(devices)
                    .map(|(b, d)| {
                        let m = model.clone().fork(d);
                        s.spawn(move || {
                            micro_step(&m, b, cfg, d).map(|(g, t)| (g.to_device::<B, Vggt<B>>(main, &m), t))
                        })
                    })
                    .collect();
                hs.into_iter()
                    .map(|h| h.join().unwrap_or_else(|_| Err(TrainError::Config("a device thread panicked".into()))))
                    .collect()
            });
            for o in outs {
                results.push(o?);
            }
        }
    }
    let mut acc = GradientsAccumulator::<Vggt<B>>::new();
    let mut sums: Vec<(String, f64)> = vec![];
    for (g, terms) in results {
        acc.accumulate(model, g);
        if sums.is_empty() {
            sums = terms.iter().map(|(k, _)| (k.clone(), 0.0)).collect();
        }
        for (s, (_, v)) in sums.iter_mut().zip(&terms) {
            s.1 += v / n;
        }
    }
    Ok((acc.grads(), sums))
}

/// Evenly spaced held-out samples, no augmentation, at the evaluation size.
fn eval_set<B: AutodiffBackend>(
    model: &Vggt<B>,
    srcs: &[Source],
    cfg: &ReconConfig,
    device: &B::Device,
) -> Result<Option<EvalMetrics>, TrainError> {
    let all: Vec<(&Source, usize)> = srcs.iter().flat_map(|s| (0..s.samples.len()).map(move |i| (s, i))).collect();
    if all.is_empty() {
        return Ok(None);
    }
    let n = cfg.data.eval_samples.min(all.len()).max(1);
    let aug = AugConfig { aspects: [cfg.data.eval_aspect; 2], ..cfg.data.aug.clone() };
    let hw = ((((aug.base_width as f64 * cfg.data.eval_aspect) / 14.0).floor() as usize * 14).max(14), aug.base_width);
    let inner = model.valid();
    let mut acc = Accumulator::default();
    let mut rng = rng_for(cfg.run.seed, u64::MAX);
    for k in 0..n {
        let (s, i) = all[k * all.len() / n];
        let b = prepare(load_sample(s, i, cfg.data.images_per_sample, hw, &aug, false, &mut rng)?, cfg);
        let o = inner.forward(images::<B::InnerBackend>(&b, device));
        let depth: Vec<f32> =
            o.depth.expect("depth head").into_data().convert::<f32>().into_vec().expect("the tensor holds f32");
        let pose: Vec<f32> = o
            .pose_enc_list
            .last()
            .expect("camera head")
            .clone()
            .into_data()
            .convert::<f32>()
            .into_vec()
            .expect("the tensor holds f32");
        acc.add(&b, &depth, &pose);
    }
    Ok(Some(acc.finish()))
}

/// Run (or resume) training into `run_dir`; `stop_after` ends early after that many optimizer
/// steps of this invocation (for tests that interrupt a run). Returns the trained model.
/// `devices[0]` holds the model and the optimizer; with more devices the micro-batches of an
/// optimizer step run in parallel, one per device (data parallelism: a copy of the model per
/// device, gradients moved to `devices[0]` and summed in micro-batch order, so the update is
/// the one the same micro-batches give on one device).
pub fn train<B: AutodiffBackend>(
    cfg: &ReconConfig,
    resolved_config: &str,
    run_dir: &Path,
    resume: bool,
    stop_after: Option<u64>,
    devices: &[B::Device],
    on: &mut dyn FnMut(&Event),
) -> Result<Vggt<B>, TrainError> {
    let device = devices.first().ok_or_else(|| TrainError::Config("no device".into()))?;
    std::fs::create_dir_all(run_dir).map_err(|e| data::error::DataError::io(run_dir, e))?;
    let mix = Mixture {
        real: sources(&cfg.data.real, Variant::Real)?,
        sim: sources(&cfg.data.sim, Variant::Sim)?,
        real_ratio: cfg.data.real_ratio,
    };
    if mix.is_empty() {
        return Err(TrainError::Config("no training samples: data.real and data.sim hold no frame folders".into()));
    }
    let (eval_real, eval_sim) =
        (sources(&cfg.data.eval_real, Variant::Real)?, sources(&cfg.data.eval_sim, Variant::Sim)?);
    let mut model = build_model::<B>(cfg, device)?;
    let mut opt = optimizer::<B>(cfg);
    let mut step = 0u64;
    if resume && let Some(dir) = checkpoint::latest(run_dir) {
        step = checkpoint::load(&dir, &mut model, &mut opt, device)?.step;
    }
    let total = cfg.run.steps as u64;
    let sched = Schedule { total, warmup: cfg.optim.warmup_steps as u64, min_lr: cfg.optim.min_lr };
    let accum = cfg.run.accum_steps.max(1) as u64;
    let end = stop_after.map_or(total, |n| (step + n).min(total));
    let when = cfg.run.cadence(end);
    on(&Event::Start { first_step: step, steps: total, train_samples: mix.len() });
    let world = crate::dist::world();
    world.validate(accum as usize)?;
    let group = crate::dist::join::<B::InnerBackend>()?;
    if let Some(g) = &group {
        g.check_same_start(step, crate::dist::checksum(&model.valid()))?;
    }
    let c = cfg.clone();
    let mut rx = crate::run::prefetch(cfg.data.workers, world.batch_keys(step, end, accum), move |k| {
        train_batch(&mix, &c.data.aug, c.data.samples_per_batch, c.data.images_per_sample, c.run.seed, k)
            .map(|b| prepare(b, &c))
    });
    // Rank 0 alone writes the run's files.
    let mut log = if world.is_main() { Some(crate::run::MetricsLog::open(run_dir)?) } else { None };
    let state = |step: u64| RunState {
        step,
        seed: cfg.run.seed,
        git_revision: data::config::git_revision(),
        config: resolved_config.to_string(),
        world_size: world.size,
    };
    while step < end {
        let t0 = std::time::Instant::now();
        let mut batches = vec![];
        for _ in (0..accum).filter(|&m| world.owns(m)) {
            batches.push(rx.next().ok_or_else(|| TrainError::Config("data worker stopped".into()))??);
        }
        let (mut grads, mut sums) = accumulated_grads(&model, batches, cfg, devices)?;
        if let Some(g) = &group {
            // Means over this rank's micro-batches → sums → the mean over all of the step's.
            let own = (accum / world.size as u64) as f64;
            let local: Vec<f64> = sums.iter().map(|s| s.1 * own).collect();
            let (summed, totals) = crate::dist::all_reduce_grads(g, &model, grads, &local, device, step)?;
            grads = summed;
            for (s, t) in sums.iter_mut().zip(totals) {
                s.1 = t / accum as f64;
            }
        }
        let obj = sums.first().map_or(f64::NAN, |s| s.1);
        if !obj.is_finite() {
            return Err(TrainError::NonFinite { step, value: obj });
        }
        let (m, norm) = opt.step(&sched, model, grads);
        model = m;
        step += 1;
        let rate = (accum as usize * cfg.data.samples_per_batch) as f64 / t0.elapsed().as_secs_f64();
        let ev = Event::Step {
            step,
            lr_heads: sched.lr(cfg.optim.lr_heads, step - 1),
            lr_backbone: sched.lr(cfg.optim.lr_backbone, step - 1),
            grad_norm: norm,
            samples_per_s: rate,
            terms: sums,
        };
        if let Some(log) = log.as_mut().filter(|_| when.logs(step)) {
            log.write(&ev)?;
        }
        on(&ev);
        if let Some(log) = log.as_mut().filter(|_| when.evaluates(step)) {
            for (set, srcs) in [("real", &eval_real), ("sim", &eval_sim)] {
                if let Some(metrics) = eval_set(&model, srcs, cfg, device)? {
                    let ev = Event::Eval { step, set: set.into(), metrics };
                    log.write(&ev)?;
                    on(&ev);
                }
            }
        }
        if when.checkpoints(step) && world.is_main() {
            let dir = checkpoint::save(run_dir, &model, &opt, &state(step))?;
            on(&Event::Checkpoint { step, dir });
        }
    }
    if let Some(g) = group {
        g.finish();
    }
    Ok(model)
}
