//! `train videogen` on the synthetic world: samples carry what the released loader builds, the
//! loss falls, an interrupted and resumed run equals the uninterrupted one, validation writes
//! its video and scores, and the run folder loads back for generation.

use burn::backend::{Autodiff, Flex};
use burn::module::{AutodiffModule, Module};
use burn::prelude::*;
use data::vgep::{COND_CHANNELS, window_intrinsics};
use models::videogen::load::load_run;
use rand::SeedableRng;
use train::videogen::trainer::{Event, train};

type A = Autodiff<Flex>;

mod common;
use common::{config, world};

fn params(m: &impl Module<Flex>) -> Vec<f32> {
    let mut v = vec![];
    struct Grab<'a>(&'a mut Vec<f32>);
    impl burn::module::ModuleVisitor<Flex> for Grab<'_> {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<Flex, D>>) {
            self.0.extend(p.val().into_data().convert::<f32>().into_vec::<f32>().unwrap());
        }
    }
    m.visit(&mut Grab(&mut v));
    v
}

#[test]
fn samples_hold_the_released_inputs() {
    let tmp = tempfile::tempdir().unwrap();
    let root = world(tmp.path(), 2);
    let (cfg, _) = config(&root, &[]);
    let (tr, val) = train::videogen::data::episodes(&cfg).unwrap();
    assert_eq!((tr.len(), val.len()), (1, 1));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let b = train::videogen::data::train_batch(&tr, &cfg, &mut rng).unwrap();
    let (t, h, w) = (b.t, b.h, b.w);
    assert_eq!((b.samples, t, h, w), (2, 6, 24, 32));
    assert_eq!(b.video.len(), 2 * 3 * 3 * t * h * w);
    assert_eq!(b.cond.len(), 2 * 3 * COND_CHANNELS * t * h * w);
    assert!(b.video.iter().all(|x| (-1.0..=1.0).contains(x)));
    let plane = t * h * w;
    for row in 0..6 {
        let ch = |c: usize| &b.cond[(row * COND_CHANNELS + c) * plane..(row * COND_CHANNELS + c + 1) * plane];
        // Ray directions are unit vectors; trajectory and Canny maps in [−1, 1].
        for p in (0..plane).step_by(37) {
            let n = (ch(6)[p].powi(2) + ch(7)[p].powi(2) + ch(8)[p].powi(2)).sqrt();
            assert!((n - 1.0).abs() < 1e-4, "{n}");
        }
        assert!(ch(0).iter().chain(ch(12)).all(|x| (-1.0..=1.0).contains(x)));
    }
    // Depth is normalised over the whole sample (all views and frames): −1 and +1 both occur.
    for s in 0..2 {
        let vals: Vec<f32> = (0..3)
            .flat_map(|v| {
                b.cond[((s * 3 + v) * COND_CHANNELS + 9) * plane..((s * 3 + v) * COND_CHANNELS + 10) * plane].to_vec()
            })
            .collect();
        let (lo, hi) = vals.iter().fold((f32::MAX, f32::MIN), |(l, h), &x| (l.min(x), h.max(x)));
        assert!((lo + 1.0).abs() < 1e-5 && (hi - 1.0).abs() < 1e-5, "{lo} {hi}");
    }
    // A crop moves the principal point; the ray through it is the camera's optical axis.
    let ep = &tr[0];
    let crop = data::vgep::Crop { x0: 8, y0: 4, w: 84, h: 63 };
    let k = window_intrinsics(&ep.intrinsics[0], &crop, (w, h));
    let crops = [crop; 3];
    let on = data::vgep::Enabled { traj: false, rays: true, depth: false, canny: false };
    let win = data::vgep::window(ep, &[5], &crops, (h, w), on, &[], None).unwrap();
    let (u, v) = (k.ppx.round() as usize, k.ppy.round() as usize);
    let d: Vec<f32> = (6..9).map(|c| win.cond[c * h * w + v * w + u]).collect();
    let z = ep.c2w[5][0].rotation * nalgebra::Vector3::z();
    let cos = d[0] as f64 * z.x + d[1] as f64 * z.y + d[2] as f64 * z.z;
    assert!(cos > 0.995, "{cos}");
}

#[test]
fn the_objective_overfits_one_clip() {
    use train::optim::{AdamW, AdamWConfig, Group, Schedule};
    let tmp = tempfile::tempdir().unwrap();
    let root = world(tmp.path(), 2);
    let (cfg, _) = config(&root, &["data.batch_size=1"]);
    let (tr, _) = train::videogen::data::episodes(&cfg).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let batch = train::videogen::data::train_batch(&tr, &cfg, &mut rng).unwrap();
    let (m, mut dit, prompt) = common::tiny_dit(&cfg);
    let codec = models::vae::codec::Codec::<Flex>::Pixel;
    let mut opt = AdamW::<A>::new(AdamWConfig {
        betas: [0.9, 0.95],
        eps: 1e-8,
        weight_decay: 5e-5,
        clip_grad_norm: 1.0,
        groups: vec![Group { prefix: String::new(), lr: 3e-3, frozen: false }],
    });
    let sched = Schedule { total: 1000, warmup: 10, min_lr: 3e-3 };
    let mut losses = vec![];
    for step in 0..150u64 {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(step);
        let bl = train::videogen::trainer::batch_loss::<A>(&m, &dit, &codec, &prompt, &batch, &cfg, &mut r);
        losses.push(bl.loss.clone().into_scalar().elem::<f64>());
        let g = bl.grads(&dit, 1.0);
        dit = opt.step(&sched, dit, g).0;
    }
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let (first, last) = (mean(&losses[..10]), mean(&losses[140..]));
    // One clip: x0 is learnable, so the velocity becomes predictable and the loss collapses.
    assert!(last < 0.45 * first, "loss {first} → {last}");
}

#[test]
fn training_logs_validates_resumes_exactly_and_loads_back() {
    let tmp = tempfile::tempdir().unwrap();
    let root = world(tmp.path(), 2);
    let dev = Default::default();
    // The loop: losses logged, the final step validates (finite scores, a side-by-side video).
    let (cfg, res) = config(&root, &["run.steps=10", "run.eval_every=0", "run.checkpoint_every=0"]);
    let mut losses = vec![];
    let mut evals = vec![];
    train::<A>(&cfg, &res, &tmp.path().join("loop"), false, None, &dev, &mut |e| match e {
        Event::Step { loss, .. } => losses.push(*loss),
        Event::Eval { psnr, ssim, video, .. } => evals.push((*psnr, *ssim, video.clone())),
        _ => {}
    })
    .unwrap();
    assert_eq!(losses.len(), 10);
    assert_eq!(evals.len(), 1);
    let (p, s, v) = &evals[0];
    assert!(p.is_finite() && *p > 3.0 && s.is_finite(), "{p} {s}");
    assert!(std::fs::metadata(v).unwrap().len() > 100);
    let metrics = std::fs::read_to_string(tmp.path().join("loop/metrics.jsonl")).unwrap();
    assert_eq!(metrics.lines().filter(|l| l.contains("\"loss\"")).count(), 10);

    // Resume (with two accumulated micro-batches per step): 3 steps, stop, resume to 6 == 6
    // straight.
    // The EMA of the weights (kept in the checkpoints) resumes exactly too; the cosine LR
    // schedule depends on the step only.
    let (cfg, res) = config(
        &root,
        &[
            "run.steps=6",
            "run.eval_every=0",
            "run.checkpoint_every=3",
            "run.accum_steps=2",
            "optim.ema_decay=0.9",
            "optim.min_lr=1e-4",
        ],
    );
    let straight = train::<A>(&cfg, &res, &tmp.path().join("a"), false, None, &dev, &mut |_| {}).unwrap();
    train::<A>(&cfg, &res, &tmp.path().join("b"), false, Some(3), &dev, &mut |_| {}).unwrap();
    assert!(tmp.path().join("b/checkpoints/step_0000003/ema.bpk").is_file());
    let resumed = train::<A>(&cfg, &res, &tmp.path().join("b"), true, None, &dev, &mut |_| {}).unwrap();
    let (pa, pb) = (params(&straight.dit.valid()), params(&resumed.dit.valid()));
    assert_eq!(pa.len(), pb.len());
    let diff = pa.iter().zip(&pb).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert_eq!(diff, 0.0, "resumed run differs by {diff}");
    let (ea, eb) = (params(straight.ema.as_ref().unwrap()), params(resumed.ema.as_ref().unwrap()));
    assert_eq!(ea, eb, "the resumed EMA differs");
    assert_ne!(ea, pa, "the EMA is not the last iterate");
    assert_eq!(params(&resumed.sampling()), eb, "generation uses the EMA");

    // The run folder loads back (config, prompt, latest checkpoint) with the weights generation
    // uses (the checkpoint's EMA).
    std::fs::write(tmp.path().join("b/config.resolved.toml"), &res).unwrap();
    let t = load_run::<Flex>(&tmp.path().join("b"), &dev).unwrap();
    assert_eq!(params(&t.dit), eb);
    assert_eq!(t.prompt.dims(), [1, 8, 64]);
}

#[test]
fn dit_gradient_checkpointing_gives_the_plain_gradients() {
    let tmp = tempfile::tempdir().unwrap();
    let root = world(tmp.path(), 2);
    let (mut cfg, _) = config(&root, &["data.batch_size=1"]);
    let (tr, _) = train::videogen::data::episodes(&cfg).unwrap();
    let batch = train::videogen::data::train_batch(&tr, &cfg, &mut rand_chacha::ChaCha8Rng::seed_from_u64(5)).unwrap();
    let (m, dit, prompt) = common::tiny_dit(&cfg);
    let codec = models::vae::codec::Codec::<Flex>::Pixel;
    let mut run = |ckpt: bool| {
        cfg.model.gradient_checkpointing = ckpt;
        // The same noise, σ and dropout draws both times.
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let bl = train::videogen::trainer::batch_loss::<A>(&m, &dit, &codec, &prompt, &batch, &cfg, &mut r);
        let loss = bl.loss.clone().into_scalar().elem::<f64>();
        (loss, common::grads_by_path(&dit, &bl.grads(&dit, 2.0)))
    };
    let ((la, a), (lb, b)) = (run(false), run(true));
    assert!((la - lb).abs() <= 1e-5 * la.abs(), "loss {la} plainly, {lb} checkpointed");
    // Every block, the patch, time and view embeddings (reached through the shared inputs' one
    // pass) and the head: the same gradients up to float summation order.
    for prefix in ["patch_embed", "time_embed", "view_embed", "view_ada", "transformer_blocks.0.", "norm_out"] {
        assert!(a.iter().any(|(p, g)| p.starts_with(prefix) && g.is_some()), "no gradient for {prefix}");
    }
    common::assert_same_grads(&a, &b, 1e-4);
}
