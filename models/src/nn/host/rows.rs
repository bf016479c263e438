//! Row-parallel helpers of the host kernels that normalise rows (`modulate`, `ln_rope2d`),
//! backend-free: the tch paths run `ln_rope2d` too.

use super::pool::threads_for;
use std::ops::Range;

/// `[B, L, H·hd]` → `[B, H, L, hd]` sizes of `qk_norm_rope` and `ln_rope2d`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Heads {
    pub b: usize,
    pub l: usize,
    pub h: usize,
    pub hd: usize,
}

/// Outputs of fewer floats than this are written on the calling thread: waking a pool worker
/// costs more than the rows (a tiny VGGT's LayerNorm is `[63, 64]`; on tch the wake-ups also
/// meet libgomp's spinning workers).
pub(crate) const INLINE_FLOATS: usize = 1 << 15;

/// Split `outs` (each `(buffer, elements per group)`) into per-thread runs of whole groups and
/// call `f(groups, pieces)` on each, in parallel; on the calling thread, in one call, when the
/// outputs hold fewer than [`INLINE_FLOATS`] floats.
pub(crate) fn par_groups(
    groups: usize,
    outs: &mut [(&mut [f32], usize)],
    f: impl Fn(Range<usize>, &mut [&mut [f32]]) + Sync,
) {
    let floats: usize = outs.iter().map(|(b, _)| b.len()).sum();
    spread(if floats < INLINE_FLOATS { 1 } else { threads_for(groups) }, groups, outs, f)
}

/// `par_groups` for per-thread accumulators: `slots` groups (one per task, each `outs` piece a
/// task's own), whatever their size; the caller picks the count (one runs inline).
pub(crate) fn par_slots(
    slots: usize,
    outs: &mut [(&mut [f32], usize)],
    f: impl Fn(Range<usize>, &mut [&mut [f32]]) + Sync,
) {
    spread(threads_for(slots), slots, outs, f)
}

fn spread(
    threads: usize,
    groups: usize,
    outs: &mut [(&mut [f32], usize)],
    f: impl Fn(Range<usize>, &mut [&mut [f32]]) + Sync,
) {
    if threads <= 1 || groups <= 1 {
        let mut all: Vec<&mut [f32]> = outs
            .iter_mut()
            .map(|(b, unit)| {
                assert_eq!(b.len(), groups * *unit, "buffer of {} elements for {groups} groups of {unit}", b.len());
                &mut **b
            })
            .collect();
        return f(0..groups, &mut all);
    }
    let per = groups.div_ceil(threads).max(1);
    let t = groups.div_ceil(per);
    let mut pieces: Vec<Vec<&mut [f32]>> = (0..t).map(|_| Vec::new()).collect();
    for (buf, unit) in outs.iter_mut() {
        assert_eq!(buf.len(), groups * *unit, "buffer of {} elements for {groups} groups of {unit}", buf.len());
        for (i, c) in buf.chunks_mut(per * *unit).enumerate() {
            pieces[i].push(c);
        }
    }
    let f = &f;
    rayon::scope(|s| {
        for (i, mut p) in pieces.into_iter().enumerate() {
            s.spawn(move |_| f(i * per..((i + 1) * per).min(groups), &mut p));
        }
    });
}

/// `Σ f(a_i, b_i)` in eight lanes.
#[inline]
pub(crate) fn sum2(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(&x, &y)| f(x, y)).sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += f(x[i], y[i]);
        }
    }
    acc.iter().sum::<f32>() + tail
}
