//! Training across processes and machines: one process per rank, the torchrun conventions
//! (`WORLD_SIZE`, `RANK`, `MASTER_ADDR`, `MASTER_PORT`). Rank 0 is the hub of the all-reduce
//! (`star`: TCP, rank-ordered sums; why not burn-collective is said there) and listens on
//! `MASTER_PORT`; the others connect to it. Per optimizer step each rank computes the
//! micro-batches `micro ≡ RANK (mod WORLD_SIZE)` of the step (the batches are a function of
//! (seed, step, micro) alone, so the shards partition exactly the batches one process would
//! draw), and the gradients are summed over ranks by one all-reduce per bucket in the module's
//! parameter order; every rank then takes the same optimizer step. Rank 0 writes the metrics,
//! checkpoints and exported weights.
//!
//! Every collective call has a deadline (`World::timeout`): a rank that stopped (killed, out of
//! memory, a lost host) ends the others with an error naming the step, not a hang.
//!
//! The binary sets the world once (`init`); the training loops read it (`world()`), so a
//! library user or a test that never calls `init` trains in one process as before.

use crate::error::TrainError;
use burn::module::{AutodiffModule, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::tensor::backend::AutodiffBackend;
use std::cell::RefCell;
use std::sync::OnceLock;

mod star;
use std::time::Duration;

/// Elements per all-reduce: larger gradients are summed in several calls (bounded extra memory).
const BUCKET: usize = 1 << 24;

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct World {
    pub size: usize,
    pub rank: usize,
    pub master_addr: String,
    pub master_port: u16,
    /// Longest wait of one collective call (registration, a step's all-reduce).
    pub timeout: Duration,
}

impl World {
    pub fn single() -> World {
        World {
            size: 1,
            rank: 0,
            master_addr: "127.0.0.1".into(),
            master_port: 29500,
            timeout: Duration::from_secs(900),
        }
    }

    pub fn is_main(&self) -> bool {
        self.rank == 0
    }

    /// Whether micro-batch `micro` of a step is this rank's.
    pub fn owns(&self, micro: u64) -> bool {
        micro % self.size as u64 == self.rank as u64
    }

    /// The batch indices (`step · accum + micro`) this rank draws for steps `first..end`.
    pub fn batch_keys(&self, first: u64, end: u64, accum: u64) -> Vec<u64> {
        (first..end).flat_map(|s| (0..accum).filter(|&m| self.owns(m)).map(move |m| s * accum + m)).collect()
    }

    /// Refuse what cannot work, naming the variable.
    pub fn validate(&self, accum_steps: usize) -> Result<(), TrainError> {
        let bad = |m: String| Err(TrainError::Config(m));
        if self.size == 0 || self.rank >= self.size {
            return bad(format!("RANK = {} must be below WORLD_SIZE = {} (and WORLD_SIZE ≥ 1)", self.rank, self.size));
        }
        if self.size > 1 && !accum_steps.is_multiple_of(self.size) {
            return bad(format!(
                "run.accum_steps = {accum_steps} is not a multiple of WORLD_SIZE = {}: each rank takes \
                 accum_steps / WORLD_SIZE micro-batches of every step (the global batch is accum_steps × batch)",
                self.size
            ));
        }
        Ok(())
    }
}

static WORLD: OnceLock<World> = OnceLock::new();

/// Set this process's world (once, before training).
pub fn init(world: World) -> Result<(), TrainError> {
    WORLD.set(world).map_err(|_| TrainError::Dist("dist::init called twice".into()))
}

/// The world set by `init`, else one process.
pub fn world() -> &'static World {
    WORLD.get_or_init(World::single)
}

/// This rank's membership of the world, summing tensors of backend `B` (the inner backend of
/// training).
pub struct Group<B: Backend> {
    world: World,
    star: RefCell<star::Star>,
    /// Steps reduced, seconds spent in their all-reduces, elements reduced.
    stats: std::cell::Cell<(u64, f64, u64)>,
    _b: std::marker::PhantomData<B>,
}

/// Join the world of `world()` (the rendezvous with rank 0); `None` in a world of one.
pub fn join<B: Backend>() -> Result<Option<Group<B>>, TrainError> {
    let w = world().clone();
    if w.size <= 1 {
        return Ok(None);
    }
    let star = star::Star::connect(&w).map_err(TrainError::Dist)?;
    tracing::info!("rank {} of {} joined (rank 0 at {}:{})", w.rank, w.size, w.master_addr, w.master_port);
    Ok(Some(Group { world: w, star: RefCell::new(star), stats: Default::default(), _b: std::marker::PhantomData }))
}

impl<B: Backend> Group<B> {
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The element-wise sum of `t` over the ranks.
    pub fn sum(&self, t: Tensor<B, 1>, what: &str) -> Result<Tensor<B, 1>, TrainError> {
        let device = t.device();
        let v: Vec<f32> = t.into_data().convert::<f32>().into_vec().map_err(|e| TrainError::Dist(format!("{e:?}")))?;
        let s = self.star.borrow_mut().sum(&v, what).map_err(TrainError::Dist)?;
        Ok(Tensor::from_floats(s.as_slice(), &device))
    }

    /// Every rank's `values` (the same count on each), rank by rank: an all-gather made of
    /// one all-reduce of a vector that is zero outside this rank's slots.
    pub fn gather(&self, values: &[f64], what: &str) -> Result<Vec<Vec<f64>>, TrainError> {
        let (n, w) = (values.len(), self.world.size);
        let mut v = vec![0f32; n * w];
        for (i, x) in values.iter().enumerate() {
            v[self.world.rank * n + i] = *x as f32;
        }
        let all = self.star.borrow_mut().sum(&v, what).map_err(TrainError::Dist)?;
        Ok(all.chunks(n.max(1)).map(|c| c.iter().map(|&x| x as f64).collect()).collect())
    }

    /// Every rank starts from the same step and the same weights (a rank that found no
    /// checkpoint, or another one, is refused before any step).
    pub fn check_same_start(&self, step: u64, checksum: f64) -> Result<(), TrainError> {
        let all = self.gather(&[step as f64, checksum], "comparing the ranks' starting points")?;
        let (s0, c0) = (all[0][0], all[0][1]);
        for (r, v) in all.iter().enumerate() {
            let same_weights = (v[1] - c0).abs() <= 1e-5 * c0.abs().max(1.0);
            if v[0] != s0 || !same_weights {
                return Err(TrainError::Dist(format!(
                    "rank {r} starts at step {} (weights checksum {:.6e}), rank 0 at step {s0} ({c0:.6e}): every rank \
                     must see the same run folder (a shared file system) and the same config",
                    v[0], v[1]
                )));
            }
        }
        Ok(())
    }

    /// Leave the world; logs the mean all-reduce time per step.
    pub fn finish(self) {
        let (steps, secs, elems) = self.stats.get();
        if steps > 0 {
            tracing::info!(
                "rank {} of {}: {steps} steps, all-reduce {:.1} ms per step on average ({:.2} MB of gradients per step)",
                self.world.rank,
                self.world.size,
                1e3 * secs / steps as f64,
                4.0 * elems as f64 / steps as f64 / 1e6
            );
        }
    }
}

/// Sum of every float parameter of `m` (a cheap fingerprint of the weights).
pub fn checksum<B: Backend, M: Module<B>>(m: &M) -> f64 {
    struct Sum(f64);
    impl<B: Backend> ModuleVisitor<B> for Sum {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<B, D>>) {
            self.0 += p.val().sum().into_scalar().elem::<f64>();
        }
    }
    let mut s = Sum(0.0);
    m.visit(&mut s);
    s.0
}

/// Each float parameter's id, shape and gradient (if this rank has one), in visiting order.
struct Collect<'a, B: AutodiffBackend> {
    grads: &'a GradientsParams,
    out: Vec<(ParamId, Vec<usize>, Option<Tensor<B::InnerBackend, 1>>)>,
}

impl<B: AutodiffBackend> ModuleVisitor<B> for Collect<'_, B> {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<B, D>>) {
        let dims = p.val().dims().to_vec();
        let n = dims.iter().product::<usize>();
        let g = self.grads.get::<B::InnerBackend, D>(p.id).map(|g| g.reshape([n]));
        self.out.push((p.id, dims, g));
    }
}

/// The gradients of `model` and `scalars` summed over the ranks. Parameters are visited in
/// module order and packed into buckets of at most `BUCKET` elements (a parameter without a
/// gradient on a rank counts as zeros there); a parameter gets a gradient where any rank had
/// one, as a single process accumulating all the micro-batches would.
pub fn all_reduce_grads<B: AutodiffBackend, M: AutodiffModule<B>>(
    group: &Group<B::InnerBackend>,
    model: &M,
    grads: GradientsParams,
    scalars: &[f64],
    device: &B::Device,
    step: u64,
) -> Result<(GradientsParams, Vec<f64>), TrainError> {
    let t0 = std::time::Instant::now();
    let mut c = Collect::<B> { grads: &grads, out: vec![] };
    model.visit(&mut c);
    let params = c.out;
    let mut head: Vec<f64> = scalars.to_vec();
    head.extend(params.iter().map(|(_, _, g)| if g.is_some() { 1.0 } else { 0.0 }));
    let head_t = Tensor::<B::InnerBackend, 1>::from_floats(
        head.iter().map(|&x| x as f32).collect::<Vec<_>>().as_slice(),
        device,
    );
    let head: Vec<f32> = group
        .sum(head_t, &format!("step {step}: summing the losses"))?
        .into_data()
        .convert::<f32>()
        .into_vec()
        .map_err(|e| TrainError::Dist(format!("{e:?}")))?;
    let mut out = GradientsParams::new();
    let mut i = 0;
    while i < params.len() {
        // One bucket: parameters i..j.
        let (mut j, mut n) = (i, 0);
        while j < params.len() && (j == i || n + params[j].1.iter().product::<usize>() <= BUCKET) {
            n += params[j].1.iter().product::<usize>();
            j += 1;
        }
        let parts: Vec<Tensor<B::InnerBackend, 1>> = params[i..j]
            .iter()
            .map(|(_, d, g)| g.clone().unwrap_or_else(|| Tensor::zeros([d.iter().product::<usize>()], device)))
            .collect();
        let summed = group.sum(Tensor::cat(parts, 0), &format!("step {step}: all-reducing the gradients"))?;
        let mut at = 0;
        for (k, (id, dims, _)) in params[i..j].iter().enumerate() {
            let len = dims.iter().product::<usize>();
            if head[scalars.len() + i + k] > 0.0 {
                register(&mut out, *id, summed.clone().slice(at..at + len), dims);
            }
            at += len;
        }
        i = j;
    }
    let (steps, secs, elems) = group.stats.get();
    let n: usize = params.iter().map(|p| p.1.iter().product::<usize>()).sum();
    group.stats.set((steps + 1, secs + t0.elapsed().as_secs_f64(), elems + n as u64));
    Ok((out, head[..scalars.len()].iter().map(|&x| x as f64).collect()))
}

/// Register a flat gradient under `id` with the parameter's rank and shape.
fn register<B: Backend>(out: &mut GradientsParams, id: ParamId, flat: Tensor<B, 1>, dims: &[usize]) {
    match dims.len() {
        1 => out.register::<B, 1>(id, flat),
        2 => out.register::<B, 2>(id, flat.reshape([dims[0], dims[1]])),
        3 => out.register::<B, 3>(id, flat.reshape([dims[0], dims[1], dims[2]])),
        4 => out.register::<B, 4>(id, flat.reshape([dims[0], dims[1], dims[2], dims[3]])),
        5 => out.register::<B, 5>(id, flat.reshape([dims[0], dims[1], dims[2], dims[3], dims[4]])),
        d => panic!("parameter of rank {d}: all_reduce_grads handles ranks 1 to 5"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ranks_shards_partition_the_batches_of_one_process() {
        let mut all = vec![];
        for rank in 0..3 {
            let w = World { size: 3, rank, ..World::single() };
            all.extend(w.batch_keys(2, 5, 6));
        }
        all.sort();
        assert_eq!(all, World::single().batch_keys(2, 5, 6));
        assert_eq!(all, (12..30).collect::<Vec<u64>>());
    }

    #[test]
    fn a_world_that_cannot_work_is_refused_by_name() {
        let w = World { size: 2, rank: 2, ..World::single() };
        assert!(w.validate(2).unwrap_err().to_string().contains("RANK = 2"));
        let w = World { size: 2, rank: 1, ..World::single() };
        assert!(w.validate(3).unwrap_err().to_string().contains("run.accum_steps = 3"));
        assert!(w.validate(4).is_ok());
    }
}
