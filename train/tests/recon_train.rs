//! `train recon` on the synthetic world: an interrupted and resumed run equals the
//! uninterrupted one bit for bit; accumulated micro-batches give the full batch's update; the
//! optimizer follows PyTorch's AdamW rules (first-step size, decoupled decay, groups, frozen
//! backbone, global-norm clip); the loss goes down.

use burn::backend::{Autodiff, Flex};
use burn::module::Module;
use burn::prelude::*;
use std::path::Path;
use train::optim::{AdamW, AdamWConfig, Group, Schedule, param_paths};
use train::recon::config::ReconConfig;
use train::recon::trainer::{micro_step, train};

mod common;
use common::recon_frames as frames;

type A = Autodiff<Flex>;

fn config(dir: &Path, steps: usize) -> ReconConfig {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/recon/synth_tiny.toml");
    let d = dir.display();
    let sets = vec![
        format!("data.real=[\"{d}/real\"]"),
        format!("data.sim=[\"{d}/sim\"]"),
        format!("data.eval_real=[\"{d}/real\"]"),
        "data.eval_sim=[]".into(),
        "data.eval_samples=2".into(),
        "data.aug.base_width=84".into(),
        format!("run.steps={steps}"),
        "run.eval_every=0".into(),
        "run.checkpoint_every=2".into(),
        "run.log_every=1".into(),
        "run.accum_steps=2".into(),
        "data.samples_per_batch=1".into(),
        "data.workers=2".into(),
    ];
    data::config::load(&root, &sets).expect("config").parse().expect("schema")
}

/// Every parameter value of `m`, in visiting order.
fn params(m: &models::vggt::Vggt<A>) -> Vec<f32> {
    struct C(Vec<f32>);
    impl burn::module::ModuleVisitor<A> for C {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<A, D>>) {
            self.0.extend(p.val().into_data().into_vec::<f32>().expect("f32"));
        }
    }
    let mut c = C(vec![]);
    m.visit(&mut c);
    c.0
}

#[test]
fn interrupted_and_resumed_run_equals_the_uninterrupted_one() {
    let dir = tempfile::tempdir().expect("tmp");
    frames(dir.path());
    let cfg = config(dir.path(), 4);
    let dev = Default::default();
    let mut events = vec![];
    let full = train::<A>(&cfg, "cfg", &dir.path().join("full"), false, None, &[dev], &mut |e| {
        events.push(serde_json::to_string(e).unwrap())
    })
    .expect("full run");
    let run = dir.path().join("split");
    let _ = train::<A>(&cfg, "cfg", &run, false, Some(2), &[dev], &mut |_| {}).expect("first half");
    assert!(train::checkpoint::latest(&run).is_some_and(|p| p.ends_with("step_0000002")));
    let mut ev2 = vec![];
    let resumed =
        train::<A>(&cfg, "cfg", &run, true, None, &[dev], &mut |e| ev2.push(serde_json::to_string(e).unwrap()))
            .expect("resumed half");
    // The second invocation really continued from the checkpoint: it started at step 2 and
    // took two steps (a fresh start would also end equal, from the same seed).
    assert!(ev2[0].contains("\"first_step\":2"), "{}", ev2[0]);
    assert_eq!(ev2.iter().filter(|e| e.contains("\"event\":\"step\"")).count(), 2);
    let (a, b) = (params(&full), params(&resumed));
    assert_eq!(a.len(), b.len());
    let diff = a.iter().zip(&b).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
    assert_eq!(diff, 0, "{diff} of {} parameters differ after resume", a.len());
    // The logged losses of steps 3–4 agree too.
    let log = |p: &Path| {
        std::fs::read_to_string(p.join("metrics.jsonl"))
            .unwrap()
            .lines()
            .filter(|l| l.contains("\"step\":3,") || l.contains("\"step\":4,"))
            .map(|l| {
                l.split("\"samples_per_s\"").next().unwrap().to_string() + l.split("\"terms\"").nth(1).unwrap_or("")
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(log(&dir.path().join("full")), log(&run));
    assert!(events.iter().any(|e| e.contains("\"event\":\"checkpoint\"")));
}

#[test]
fn accumulated_micro_batches_give_the_full_batch_update() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut cfg = config(dir.path(), 1);
    let dev = Default::default();
    let model = models::nn::init_seeded(&dev, 0, || models::vggt::VggtConfig::tiny().init::<A>(&dev));
    let batch = train::bench::random_recon_batch(2, 3, 28, 28);
    let sched = Schedule { total: 10, warmup: 0, min_lr: 0.0 };
    cfg.run.accum_steps = 1;
    let (g_full, _) = micro_step(&model, &batch, &cfg, &dev).expect("full batch");
    let mut o1 = train::recon::trainer::optimizer::<A>(&cfg);
    let before = params(&model);
    let (m_full, n_full) = o1.step(&sched, model.clone(), g_full);
    assert!(before == params(&model), "the step must not touch the model it was given a clone of");
    cfg.run.accum_steps = 2;
    // The trainer's own accumulation path, on one device.
    let (g_acc, _) =
        train::recon::trainer::accumulated_grads(&model, vec![batch.sample(0), batch.sample(1)], &cfg, &[dev])
            .expect("micro batches");
    let mut o2 = train::recon::trainer::optimizer::<A>(&cfg);
    let (m_acc, n_acc) = o2.step(&sched, model.clone(), g_acc);
    assert!((n_full - n_acc).abs() <= 1e-4 * n_full, "gradient norms {n_full} vs {n_acc}");
    let (a, b, p0) = (params(&m_full), params(&m_acc), params(&model));
    let moved = a.iter().zip(&p0).filter(|(x, y)| x != y).count();
    assert!(moved > a.len() / 2, "the step moved {moved} of {} parameters", a.len());
    let worst = a
        .iter()
        .zip(&b)
        .zip(&p0)
        .map(|((x, y), z)| (x - y).abs() / (x - z).abs().max(1e-12))
        .filter(|e| e.is_finite())
        .fold(0f32, f32::max);
    // Adam normalises by √v: where a gradient is ~0 the update is noise-sensitive, so compare
    // relative to the step taken and allow 1 % there.
    let close = a.iter().zip(&b).filter(|(x, y)| (*x - *y).abs() <= 1e-6 + 1e-3 * x.abs()).count();
    assert!(close as f64 >= 0.99 * a.len() as f64, "{close} of {} parameters agree (worst relative {worst})", a.len());
}

#[test]
fn two_devices_in_parallel_give_the_one_device_update() {
    let dev: burn::tensor::Device<A> = Default::default();
    let dir = tempfile::tempdir().expect("tmp");
    let mut cfg = config(dir.path(), 1);
    cfg.run.accum_steps = 2;
    let model = models::nn::init_seeded(&dev, 0, || models::vggt::VggtConfig::tiny().init::<A>(&dev));
    let batch = train::bench::random_recon_batch(2, 3, 28, 28);
    let parts = vec![batch.sample(0), batch.sample(1)];
    let (g1, t1) = train::recon::trainer::accumulated_grads(&model, parts.clone(), &cfg, &[dev]).expect("one device");
    let (g2, t2) = train::recon::trainer::accumulated_grads(&model, parts, &cfg, &[dev, dev]).expect("two devices");
    assert_eq!(t1, t2, "the same losses");
    let sched = Schedule { total: 10, warmup: 0, min_lr: 0.0 };
    let (m1, n1) = train::recon::trainer::optimizer::<A>(&cfg).step(&sched, model.clone(), g1);
    let (m2, n2) = train::recon::trainer::optimizer::<A>(&cfg).step(&sched, model.clone(), g2);
    assert_eq!(n1.to_bits(), n2.to_bits(), "gradient norms {n1} vs {n2}");
    let (a, b) = (params(&m1), params(&m2));
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "the parallel update differs");
}

#[test]
fn adamw_follows_pytorch_rules_groups_frozen_and_global_clip() {
    let dev = Default::default();
    let model = models::nn::init_seeded(&dev, 0, || models::vggt::VggtConfig::tiny().init::<A>(&dev));
    let batch = train::bench::random_recon_batch(1, 3, 28, 28);
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = config(dir.path(), 1);
    let (g, _) = micro_step(&model, &batch, &cfg, &dev).expect("grads");
    let cfg_of = |wd: f64, clip: f64, frozen: bool| AdamWConfig {
        betas: [0.9, 0.999],
        eps: 1e-8,
        weight_decay: wd,
        clip_grad_norm: clip,
        groups: vec![
            Group { prefix: "aggregator".into(), lr: 1e-3, frozen },
            Group { prefix: String::new(), lr: 1e-2, frozen: false },
        ],
    };
    let sched = Schedule { total: 1, warmup: 0, min_lr: 0.0 };
    let paths = param_paths::<A, _>(&model);
    let split_at = paths.iter().position(|(p, _)| !p.starts_with("aggregator")).expect("heads after the aggregator");
    assert!(paths[..split_at].iter().all(|(p, _)| p.starts_with("aggregator")));
    let p0 = params(&model);
    // First Adam step: |Δp| = lr·|g|/(|g|+ε) ≈ lr wherever g ≠ 0; no decay with wd = 0.
    let (m1, _) = AdamW::<A>::new(cfg_of(0.0, 0.0, false)).step(&sched, model.clone(), copy_grads(&g, &model));
    let p1 = params(&m1);
    let sizes: Vec<usize> = {
        struct S(Vec<usize>);
        impl burn::module::ModuleVisitor<A> for S {
            fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<A, D>>) {
                self.0.push(p.val().shape().num_elements());
            }
        }
        let mut s = S(vec![]);
        model.visit(&mut s);
        s.0
    };
    let backbone_len: usize = sizes[..split_at].iter().sum();
    let step_sizes = |a: &[f32], b: &[f32], r: std::ops::Range<usize>| -> Vec<f32> {
        r.map(|i| (a[i] - b[i]).abs()).filter(|d| *d > 0.0).collect()
    };
    let bb = step_sizes(&p1, &p0, 0..backbone_len);
    let hd = step_sizes(&p1, &p0, backbone_len..p0.len());
    let median = |mut v: Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    assert!((median(bb.clone()) - 1e-3).abs() < 1e-4, "backbone step {}", median(bb));
    assert!((median(hd.clone()) - 1e-2).abs() < 1e-3, "head step {}", median(hd));
    // Frozen backbone: backbone bit-identical, heads move.
    let (m2, _) = AdamW::<A>::new(cfg_of(0.0, 0.0, true)).step(&sched, model.clone(), copy_grads(&g, &model));
    let p2 = params(&m2);
    assert!(p2[..backbone_len].iter().zip(&p0).all(|(a, b)| a.to_bits() == b.to_bits()));
    assert!(p2[backbone_len..] != p0[backbone_len..]);
    // Decoupled weight decay: with wd the result is p·(1 − lr·wd) minus the same Adam step.
    let (m3, _) = AdamW::<A>::new(cfg_of(0.5, 0.0, false)).step(&sched, model.clone(), copy_grads(&g, &model));
    let p3 = params(&m3);
    // A head parameter that has a gradient (parameters without one are skipped, as torch).
    let i = (backbone_len..p0.len()).find(|&i| p1[i] != p0[i]).expect("a head parameter moved");
    let expect = p0[i] * (1.0 - 1e-2 * 0.5) - (p0[i] - p1[i]);
    assert!((p3[i] - expect).abs() < 1e-6, "decay: {} vs {expect}", p3[i]);
    // Global-norm clipping: the Adam step is scale-invariant, so compare the reported norm
    // and check that the first moments were scaled (second step differs from unclipped).
    let mut oc = AdamW::<A>::new(cfg_of(0.0, 1e-3, false));
    let (_, norm) = oc.step(&sched, model.clone(), copy_grads(&g, &model));
    let mut ou = AdamW::<A>::new(cfg_of(0.0, 0.0, false));
    let (_, norm_u) = ou.step(&sched, model.clone(), copy_grads(&g, &model));
    assert!((norm - norm_u).abs() < 1e-9 && norm > 1e-3);
    let (mc, mu) = (oc.state.values().next().unwrap().m.clone(), ou.state.values().next().unwrap().m.clone());
    let ratio = (mc.abs().sum().into_scalar() / mu.abs().sum().into_scalar()) as f64;
    assert!((ratio - 1e-3 / (norm + 1e-6)).abs() < 1e-4 * ratio, "clip ratio {ratio} vs {}", 1e-3 / norm);
}

/// A copy of `GradientsParams` (re-registering every gradient of `m`'s parameters).
fn copy_grads(g: &burn::optim::GradientsParams, m: &models::vggt::Vggt<A>) -> burn::optim::GradientsParams {
    struct C<'a> {
        from: &'a burn::optim::GradientsParams,
        to: burn::optim::GradientsParams,
    }
    impl burn::module::ModuleVisitor<A> for C<'_> {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<A, D>>) {
            if let Some(t) = self.from.get::<Flex, D>(p.id) {
                self.to.register::<Flex, D>(p.id, t);
            }
        }
    }
    let mut c = C { from: g, to: burn::optim::GradientsParams::new() };
    m.visit(&mut c);
    c.to
}

#[test]
fn bf16_forward_reaches_the_f32_master_weights() {
    let dev = Default::default();
    let model = models::nn::init_seeded(&dev, 0, || models::vggt::VggtConfig::tiny().init::<A>(&dev));
    let dir = tempfile::tempdir().expect("tmp");
    let mut cfg = config(dir.path(), 1);
    cfg.optim.bf16 = true;
    let batch = train::bench::random_recon_batch(1, 3, 28, 28);
    let (g, terms) = micro_step(&model, &batch, &cfg, &dev).expect("bf16 step");
    assert!(terms[0].1.is_finite() && terms[0].1 > 0.0, "{terms:?}");
    let gw =
        g.get::<Flex, 2>(model.aggregator.frame_blocks[0].attn.qkv.weight.id).expect("gradient on the f32 parameter");
    assert_eq!(gw.dtype(), burn::tensor::DType::F32);
    let s: f32 = gw.abs().sum().into_scalar();
    assert!(s.is_finite() && s > 0.0);
    cfg.optim.bf16 = false;
    let (_, t32) = micro_step(&model, &batch, &cfg, &dev).expect("f32 step");
    assert!((terms[0].1 - t32[0].1).abs() < 0.05 * t32[0].1, "bf16 objective {} vs f32 {}", terms[0].1, t32[0].1);
}

#[test]
fn the_loss_goes_down_on_a_fixed_batch() {
    let dev = Default::default();
    let dir = tempfile::tempdir().expect("tmp");
    let mut cfg = config(dir.path(), 1);
    cfg.run.accum_steps = 1;
    let mut model = train::recon::trainer::build_model::<A>(&cfg, &dev).expect("model");
    let mut opt = train::recon::trainer::optimizer::<A>(&cfg);
    let sched = Schedule { total: 1000, warmup: 0, min_lr: 0.0 };
    let batch = train::bench::random_recon_batch(1, 3, 28, 28);
    let mut losses = vec![];
    for _ in 0..12 {
        let (g, terms) = micro_step(&model, &batch, &cfg, &dev).expect("step");
        losses.push(terms[0].1);
        model = opt.step(&sched, model, g).0;
    }
    eprintln!("objective per step: {losses:?}");
    assert!(losses[11] < 0.7 * losses[0], "objective {:?}", losses);
}

/// Each parameter's gradient by path (`None`: no gradient).
#[test]
fn gradient_checkpointing_gives_the_plain_gradients() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut cfg = config(dir.path(), 1);
    let dev = Default::default();
    let model = models::nn::init_seeded(&dev, 3, || models::vggt::VggtConfig::tiny().init::<A>(&dev));
    let batch = train::bench::random_recon_batch(1, 3, 28, 28);
    cfg.model.gradient_checkpointing = false;
    let (g_plain, t_plain) = micro_step(&model, &batch, &cfg, &dev).expect("plain");
    cfg.model.gradient_checkpointing = true;
    let (g_ckpt, t_ckpt) = micro_step(&model, &batch, &cfg, &dev).expect("checkpointed");
    // The untracked forward takes the inference kernels (a few ulp from the autodiff ones).
    for ((n, a), (_, b)) in t_plain.iter().zip(&t_ckpt) {
        assert!((a - b).abs() <= 1e-5 * a.abs().max(1e-3), "{n}: {a} plainly, {b} checkpointed");
    }
    let (a, b) = (common::grads_by_path(&model, &g_plain), common::grads_by_path(&model, &g_ckpt));
    // Every DINO, frame and global block, the embedding and the heads: the same gradients up to
    // float summation order.
    common::assert_same_grads(&a, &b, 1e-4);
}
