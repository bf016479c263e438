//! `train policy`: the small visuomotor policy (`models::policy`) on a LeRobot dataset (v3.0 or
//! v2.1, read with `data::lerobot::read`), as `infer run` writes it. One trainer and one config
//! for every row of the policy table: only the data changes.
//!
//! Samples: a random frame of a random episode (seeded per step), its three views, its
//! normalised state, and the next `horizon` normalised actions (the last one repeated past the
//! episode's end). L1 loss, AdamW with a cosine schedule, checkpoints with exact resume. The run
//! folder gets `policy.json`, `norm.json` and `model.bpk`, what `infer policy-eval` loads.

use crate::checkpoint::{self, RunState};
use crate::optim::{AdamW, AdamWConfig, Group, Schedule};
use crate::run::{MetricsLog, RunSection, rng_for};
use burn::module::AutodiffModule;
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;
use data::lerobot::read::Dataset;
use models::policy::{CONFIG_FILE, NORM_FILE, Norm, Policy, PolicyConfig};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyTrainConfig {
    pub run: RunSection,
    pub data: PolicyData,
    pub model: PolicyModel,
    pub optim: PolicyOptim,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyData {
    /// LeRobot dataset folders (v3.0 or v2.1), used together.
    pub datasets: Vec<String>,
    /// Video features, in the policy's view order.
    pub cameras: Vec<String>,
    /// Random-shift augmentation (DrQ, Diffusion Policy's crops): each view of each sample is
    /// moved by up to this many pixels in each direction, edges replicated. 0 = off.
    #[serde(default)]
    pub shift: usize,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyModel {
    pub horizon: usize,
    pub channels: usize,
    pub features: usize,
    pub hidden: usize,
    /// `"keypoints"` (spatial softmax, the default) or `"flatten"` (the first measurement's).
    #[serde(default = "keypoints")]
    pub encoder: String,
}

fn keypoints() -> String {
    "keypoints".into()
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyOptim {
    pub lr: f64,
    pub min_lr: f64,
    pub weight_decay: f64,
    pub batch_size: usize,
}

/// Every frame of every episode in memory: views `[t][view]` as planar bytes (a 400-demo
/// dataset at 64×48 is 1.4 GB so, 4× that as f32).
struct Episodes {
    images: Vec<Vec<Vec<u8>>>,
    state: Vec<Vec<Vec<f32>>>,
    action: Vec<Vec<Vec<f32>>>,
    size: (usize, usize),
}

fn load_data(cfg: &PolicyTrainConfig) -> Result<Episodes, crate::error::TrainError> {
    let mut e = Episodes { images: vec![], state: vec![], action: vec![], size: (0, 0) };
    for root in &cfg.data.datasets {
        let d = Dataset::open(Path::new(root))?;
        // Each file read once for all its episodes.
        let mut cams: Vec<Vec<Vec<data::video::RgbFrame>>> =
            cfg.data.cameras.iter().map(|c| d.frames_all(c)).collect::<data::Result<_>>()?;
        for (k, (s, a)) in d.rows_all()?.into_iter().enumerate() {
            let views: Vec<Vec<data::video::RgbFrame>> = cams.iter_mut().map(|c| std::mem::take(&mut c[k])).collect();
            let (w, h) = (views[0][0].width as usize, views[0][0].height as usize);
            if e.size == (0, 0) {
                e.size = (h, w);
            } else if e.size != (h, w) {
                return Err(crate::error::TrainError::Config(format!(
                    "{root}: {w}×{h} frames, the first dataset's are {}×{}",
                    e.size.1, e.size.0
                )));
            }
            let planar = |f: &data::video::RgbFrame| -> Vec<u8> {
                (0..3).flat_map(|c| f.data.chunks_exact(3).map(move |p| p[c])).collect()
            };
            e.images.push((0..s.len()).map(|t| views.iter().flat_map(|v| planar(&v[t])).collect()).collect());
            e.state.push(s);
            e.action.push(a);
        }
    }
    if e.state.is_empty() {
        return Err(crate::error::TrainError::Config("data.datasets hold no episode".into()));
    }
    Ok(e)
}

/// A planar `[3, h, w]` image moved by (`dx`, `dy`) pixels, edges replicated, in [0, 1].
fn shifted(v: &[u8], h: usize, w: usize, dx: i64, dy: i64) -> impl Iterator<Item = f32> + '_ {
    let clamp = |x: i64, m: usize| x.clamp(0, m as i64 - 1) as usize;
    (0..3 * h * w).map(move |i| {
        let (c, y, x) = (i / (h * w), (i / w) % h, i % w);
        v[c * h * w + clamp(y as i64 - dy, h) * w + clamp(x as i64 - dx, w)] as f32 / 255.0
    })
}

/// A batch: images `[N, V, 3, H, W]`, normalised state `[N, S]`, normalised targets `[N, H, A]`.
fn batch<B: Backend>(
    e: &Episodes,
    norm: &Norm,
    cfg: &PolicyConfig,
    n: usize,
    shift: usize,
    rng: &mut impl Rng,
    dev: &B::Device,
) -> (Tensor<B, 5>, Tensor<B, 2>, Tensor<B, 3>) {
    let (mut im, mut st, mut ac) = (vec![], vec![], vec![]);
    for _ in 0..n {
        let k = rng.gen_range(0..e.state.len());
        let t = rng.gen_range(0..e.state[k].len());
        let (h, w) = e.size;
        for view in e.images[k][t].chunks_exact(3 * h * w) {
            let s = shift as i64;
            let (dx, dy) = if s > 0 { (rng.gen_range(-s..=s), rng.gen_range(-s..=s)) } else { (0, 0) };
            im.extend(shifted(view, h, w, dx, dy));
        }
        st.extend(norm.state(&e.state[k][t]));
        for h in 0..cfg.horizon {
            ac.extend(norm.action(&e.action[k][(t + h).min(e.action[k].len() - 1)]));
        }
    }
    let (h, w) = e.size;
    (
        Tensor::<B, 1>::from_floats(im.as_slice(), dev).reshape([n, cfg.views, 3, h, w]),
        Tensor::<B, 1>::from_floats(st.as_slice(), dev).reshape([n, cfg.state_dim]),
        Tensor::<B, 1>::from_floats(ac.as_slice(), dev).reshape([n, cfg.horizon, cfg.action_dim]),
    )
}

/// Train (or resume from the latest checkpoint) into `dir`, stopping after `stop` steps when
/// given (with a checkpoint; `model.bpk` only at the run's end); `on(step, loss)` after each
/// logged step. Returns the last loss.
pub fn train<B: AutodiffBackend>(
    cfg: &PolicyTrainConfig,
    resolved: &str,
    dir: &Path,
    dev: &B::Device,
    stop: Option<u64>,
    on: &mut dyn FnMut(u64, f64),
) -> Result<f64, crate::error::TrainError> {
    let e = load_data(cfg)?;
    let all_s: Vec<Vec<f32>> = e.state.iter().flatten().cloned().collect();
    let all_a: Vec<Vec<f32>> = e.action.iter().flatten().cloned().collect();
    let ((sm, ss), (am, as_)) = (Norm::moments(&all_s), Norm::moments(&all_a));
    let norm = Norm { state_mean: sm, state_std: ss, action_mean: am, action_std: as_ };
    let m = &cfg.model;
    let pcfg = PolicyConfig::new(e.size.0, e.size.1, all_s[0].len(), all_a[0].len())
        .with_views(cfg.data.cameras.len())
        .with_horizon(m.horizon)
        .with_channels(m.channels)
        .with_features(m.features)
        .with_hidden(m.hidden)
        .with_encoder(m.encoder.clone());
    if !["keypoints", "flatten"].contains(&m.encoder.as_str()) {
        return Err(crate::error::TrainError::Config(format!(
            "model.encoder = {:?}: expected \"keypoints\" or \"flatten\"",
            m.encoder
        )));
    }
    data::atomic::write_json(&dir.join(NORM_FILE), &norm)?;
    data::atomic::write_bytes(
        &dir.join(CONFIG_FILE),
        serde_json::to_string_pretty(&pcfg).unwrap_or_default().as_bytes(),
    )?;
    // Seeded init: every run of a config starts from the same weights.
    let mut model: Policy<B> = models::nn::init_seeded(dev, cfg.run.seed, || pcfg.init(dev));
    let mut opt = AdamW::<B>::new(AdamWConfig {
        betas: [0.9, 0.999],
        eps: 1e-8,
        weight_decay: cfg.optim.weight_decay,
        clip_grad_norm: 1.0,
        groups: vec![Group { prefix: String::new(), lr: cfg.optim.lr, frozen: false }],
    });
    let mut step = 0u64;
    if let Some(ck) = checkpoint::latest(dir) {
        step = checkpoint::load(&ck, &mut model, &mut opt, dev)?.step;
    }
    let sched = Schedule { total: cfg.run.steps as u64, warmup: 0, min_lr: cfg.optim.min_lr };
    let end = stop.unwrap_or(cfg.run.steps as u64).min(cfg.run.steps as u64);
    let cad = cfg.run.cadence(end);
    let mut log = MetricsLog::open(dir)?;
    let mut loss_v = f64::NAN;
    while step < end {
        let mut rng = rng_for(cfg.run.seed, step);
        let (im, st, target) = batch::<B>(&e, &norm, &pcfg, cfg.optim.batch_size, cfg.data.shift, &mut rng, dev);
        let loss = (model.forward(&pcfg, im, st) - target).abs().mean();
        loss_v = loss.clone().into_scalar().elem::<f64>();
        if !loss_v.is_finite() {
            return Err(crate::error::TrainError::NonFinite { step, value: loss_v });
        }
        let g = burn::optim::GradientsParams::from_grads(loss.backward(), &model);
        model = opt.step(&sched, model, g).0;
        step += 1;
        if cad.logs(step) {
            log.write(&serde_json::json!({"event": "step", "step": step, "loss": loss_v}))?;
            on(step, loss_v);
        }
        if cad.checkpoints(step) {
            let state = RunState {
                step,
                seed: cfg.run.seed,
                git_revision: data::config::git_revision(),
                config: resolved.into(),
                world_size: 1,
            };
            checkpoint::save(dir, &model, &opt, &state)?;
        }
    }
    if end == cfg.run.steps as u64 {
        models::import::save_burnpack(&model.valid(), &dir.join("model.bpk"))?;
    }
    Ok(loss_v)
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_shift_moves_the_image_and_replicates_the_edge() {
        // 1 × 2 × 3 per channel: rows [0 1 2] [3 4 5]; shifted right by one, down by zero.
        let v: Vec<u8> = (0..18).map(|i| i * 15).collect();
        let s: Vec<f32> = super::shifted(&v, 2, 3, 1, 0).map(|x| x * 255.0 / 15.0).collect();
        let near = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4);
        assert!(near(&s[..6], &[0.0, 0.0, 1.0, 3.0, 3.0, 4.0]), "{s:?}");
        assert!(near(&s[6..12], &[6.0, 6.0, 7.0, 9.0, 9.0, 10.0]), "{s:?}");
        let s: Vec<f32> = super::shifted(&v, 2, 3, 0, -1).map(|x| x * 255.0 / 15.0).collect();
        assert!(near(&s[..6], &[3.0, 4.0, 5.0, 3.0, 4.0, 5.0]), "{s:?}");
    }
}
