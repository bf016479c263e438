//! The workers of the CPU kernels: the worker count, parallel chunks, and the pointer wrapper the
//! workers write through. The workers are tasks of a `rayon::scope` on rayon's global pool (the
//! one Flex and the GEMM crate use), so a kernel call spawns no thread. Backend-free: the tch
//! paths run the same attention kernels (`nn::tch::sdpa`).

pub(crate) struct SendPtr(pub(crate) *mut f32);
// SAFETY: the kernels share one output buffer between the tasks of one `rayon::scope` (the
// pool's worker threads), each writing a disjoint region; the buffer outlives the scope.
unsafe impl Send for SendPtr {}
// SAFETY: as above (shared by reference between the scoped workers).
unsafe impl Sync for SendPtr {}

pub(crate) fn threads_for(jobs: usize) -> usize {
    rayon::current_num_threads().min(jobs.max(1))
}

/// Run `f(index, chunk)` over the `len`-float chunks of `out` on all cores (contiguous runs of
/// chunks per task); on the calling thread when `out` holds fewer than `rows::INLINE_FLOATS`.
pub(crate) fn par_chunks(out: &mut [f32], len: usize, f: impl Fn(usize, &mut [f32]) + Sync) {
    let chunks = out.len() / len.max(1);
    if out.len() < super::rows::INLINE_FLOATS {
        out.chunks_mut(len.max(1)).enumerate().for_each(|(i, c)| f(i, c));
        return;
    }
    let per = chunks.div_ceil(threads_for(chunks)).max(1);
    let f = &f;
    rayon::scope(|s| {
        for (ci, run) in out.chunks_mut(per * len.max(1)).enumerate() {
            s.spawn(move |_| {
                for (pi, chunk) in run.chunks_mut(len.max(1)).enumerate() {
                    f(ci * per + pi, chunk);
                }
            });
        }
    });
}
