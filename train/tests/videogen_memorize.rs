//! Training and sampling agree: a model that has memorised one clip regenerates it through the
//! real sampler (6 Euler steps from σ_max, memory frames, the same conditions) — the check that
//! the objective's noise levels, timesteps, output parameterisation and memory-frame handling
//! match the sampler's, which a falling loss alone does not show.
//!
//! With the x0 head (`model.prediction = "x0"`) 400 steps reach 36.6 dB (300: ~31 dB). The released velocity
//! head at the same size and budget reaches ~21 dB: its loss at σ < 1/8 stays at 0.56 (it must
//! carry the input's noise through a 64-wide network to its output), against 0.004 for x0.

use burn::backend::{Autodiff, Flex};
use burn::module::AutodiffModule;
use burn::prelude::*;
use data::vgep::Enabled;
use models::videogen::generate::{GenOptions, Generator};
use rand::SeedableRng;
use train::optim::{AdamW, AdamWConfig, Group, Schedule};

type A = Autodiff<Flex>;

mod common;

#[test]
fn a_memorised_clip_is_regenerated_by_the_sampler() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::world(tmp.path(), 1);
    let off = [
        "model.prediction=\"x0\"",
        "data.sample_size=[16, 24]",
        "data.batch_size=1",
        "data.val_episodes=0",
        "data.random_crop=false",
        "data.colour_jitter=0.0",
        "conditions.depth_dropout=0.0",
        "conditions.canny_dropout=0.0",
        "conditions.all_dropout=0.0",
        "conditions.traj_dropout=0.0",
        "conditions.rays_dropout=0.0",
    ];
    let (cfg, _) = common::config(&root, &off);
    let (tr, _) = train::videogen::data::episodes(&cfg).unwrap();
    let ep = &tr[0];
    let (np, chunk) = (cfg.data.n_previous, cfg.data.chunk);
    // The clip generation starts with: the first frame as every memory frame, then frames
    // 1 … chunk (conditions of timeline 0 … 0, 1 … chunk).
    let idx: Vec<usize> = std::iter::repeat_n(0, np).chain(1..=chunk).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let clip = train::videogen::data::sample(ep, &idx, &cfg, false, &mut rng).unwrap();

    let (m, mut dit, prompt) = common::tiny_dit(&cfg);
    let codec = models::vae::codec::Codec::<Flex>::Pixel;
    let lr = 3e-3;
    let mut opt = AdamW::<A>::new(AdamWConfig {
        betas: [0.9, 0.95],
        eps: 1e-8,
        weight_decay: 0.0,
        clip_grad_norm: 1.0,
        groups: vec![Group { prefix: String::new(), lr, frozen: false }],
    });
    let steps = 400u64;
    let sched = Schedule { total: steps, warmup: 20, min_lr: lr * 0.05 };
    let mut losses = vec![];
    let mut buckets = train::videogen::objective::SigmaBuckets::default();
    for step in 0..steps {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(step);
        let bl = train::videogen::trainer::batch_loss::<A>(&m, &dit, &codec, &prompt, &clip, &cfg, &mut r);
        if step >= steps / 2 {
            bl.by_sigma.iter().for_each(|(s, l)| buckets.add(*s, *l));
        }
        losses.push(bl.loss.clone().into_scalar().elem::<f64>());
        let g = bl.grads(&dit, 1.0);
        dit = opt.step(&sched, dit, g).0;
    }
    let tail = losses[losses.len() - 20..].iter().sum::<f64>() / 20.0;
    eprintln!("loss by σ bucket over the second half: {:?}", buckets.take());

    let inner = dit.valid();
    let g = Generator { cfg: &m, dit: &inner, codec: &codec, prompt, model: &cfg.model };
    let (h, w) = (cfg.data.sample_size[0], cfg.data.sample_size[1]);
    let o = GenOptions {
        size: (h, w),
        chunk,
        n_prev: np,
        steps: 6,
        on: Enabled::ALL,
        off_by_four: false,
        max_frames: Some(chunk + 1),
        window_depth_range: false,
        seed: 1,
    };
    let made = g.episode(ep, &o, &mut |_, _| {}).unwrap();
    assert_eq!(made.len(), chunk + 1);
    let t = idx.len();
    let mut psnr = vec![];
    for f in 1..=chunk {
        let truth = data::vgep::views_frame(&clip.video, t, h * w, np - 1 + f);
        for v in 0..3 {
            psnr.push(data::vgep::psnr(&made[f][v], &truth[v]));
        }
    }
    let mean = psnr.iter().sum::<f64>() / psnr.len() as f64;
    eprintln!(
        "memorised clip: loss {:.4} → {tail:.4}; regenerated PSNR {mean:.2} dB (min {:.2})",
        losses[0],
        psnr.iter().cloned().fold(f64::INFINITY, f64::min)
    );
    assert!(
        mean >= 30.0,
        "the sampler does not regenerate the memorised clip: {mean:.2} dB (loss {tail:.4}); per frame/view {psnr:?}"
    );
}

/// A residual head starts as an exact copy: its zero output projection (set by `build`) gives
/// x̂0 = the first memory frame, so the real sampler returns the first frame for every future
/// frame, up to the σ_min share of the start noise.
#[test]
fn a_fresh_residual_head_copies_its_memory_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let root = common::world(tmp.path(), 1);
    let (cfg, _) = common::config(&root, &["model.prediction=\"residual\"", "data.val_episodes=0"]);
    let (tr, _) = train::videogen::data::episodes(&cfg).unwrap();
    let codec = models::vae::codec::Codec::<Flex>::Pixel;
    let m = train::videogen::trainer::model_config(&cfg, 3).unwrap();
    assert_eq!(m.embed.in_channels, 19 + 3, "the reference frame's channels are input");
    let dit = train::videogen::trainer::build::<Flex>(&cfg, &m, &Default::default(), &mut |_| {}).unwrap();
    let (ps, pv) = train::videogen::trainer::prompt(&cfg, m.block.text_dim).unwrap();
    let prompt = Tensor::<Flex, 1>::from_floats(pv.as_slice(), &Default::default()).reshape([ps[0], ps[1], ps[2]]);
    let g = Generator { cfg: &m, dit: &dit, codec: &codec, prompt, model: &cfg.model };
    let (h, w) = (cfg.data.sample_size[0], cfg.data.sample_size[1]);
    let o = GenOptions {
        size: (h, w),
        chunk: cfg.data.chunk,
        n_prev: cfg.data.n_previous,
        steps: 6,
        on: Enabled::ALL,
        off_by_four: false,
        max_frames: Some(2 * cfg.data.chunk + 1),
        window_depth_range: false,
        seed: 1,
    };
    let made = g.episode(&tr[0], &o, &mut |_, _| {}).unwrap();
    assert_eq!(made.len(), 2 * cfg.data.chunk + 1);
    for (f, views) in made.iter().enumerate().skip(1) {
        for v in 0..3 {
            let p = data::vgep::psnr(&views[v], &made[0][v]);
            assert!(p > 45.0, "frame {f} view {v}: {p:.1} dB from the first frame");
        }
    }
}
