//! Plumbing shared by the training loops: the `[run]` section, seeded per-draw generators,
//! batches prepared ahead by worker threads, and the append-only `metrics.jsonl`.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::mpsc;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    pub name: String,
    /// Parent folder of the run folders (`<out_dir>/<name>/`).
    pub out_dir: String,
    pub seed: u64,
    /// Optimizer steps.
    pub steps: usize,
    /// Micro-batches per optimizer step (the loss of each is divided by this).
    pub accum_steps: usize,
    /// Optimizer steps between evaluations (0 = only at the end).
    pub eval_every: usize,
    pub log_every: usize,
    /// Optimizer steps between checkpoints (0 = only at the end).
    pub checkpoint_every: usize,
    /// Devices for data parallelism (micro-batches of a step run one per device; see
    /// `trainer::accumulated_grads`). 1 = one device.
    pub devices: usize,
}

/// When a step of either loop logs, evaluates and checkpoints: every `log_every` /
/// `eval_every` / `checkpoint_every` steps (0 = never on an interval), and the run's last
/// step does all three; `end` is where this invocation stops (`--stop-after`), which logs and
/// checkpoints so that a resumed run continues from it.
#[derive(Clone, Copy, Debug)]
pub struct Cadence {
    log_every: u64,
    eval_every: u64,
    checkpoint_every: u64,
    total: u64,
    end: u64,
}

impl RunSection {
    pub fn cadence(&self, end: u64) -> Cadence {
        let n = |v: usize| v as u64;
        Cadence {
            log_every: n(self.log_every.max(1)),
            eval_every: n(self.eval_every),
            checkpoint_every: n(self.checkpoint_every),
            total: n(self.steps),
            end,
        }
    }
}

impl Cadence {
    fn every(n: u64, step: u64) -> bool {
        n > 0 && step.is_multiple_of(n)
    }
    pub fn logs(&self, step: u64) -> bool {
        Self::every(self.log_every, step) || step == self.end
    }
    pub fn evaluates(&self, step: u64) -> bool {
        Self::every(self.eval_every, step) || step == self.total
    }
    pub fn checkpoints(&self, step: u64) -> bool {
        Self::every(self.checkpoint_every, step) || step == self.total || step == self.end
    }
}

/// A generator for draw k of stream `seed` (batches: one stream per run).
pub fn rng_for(seed: u64, k: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(k);
    r
}

/// Batches `keys[0], keys[1], …` in order, made by `workers` threads (the i-th key by worker
/// i mod W, at most two ahead each); `next()` returns them in order. `make(k)` must depend
/// only on k (and its captures), so a resumed run draws the batches of the uninterrupted one
/// and the ranks of a multi-process run (`dist`) draw disjoint parts of the same batches.
pub struct Prefetch<T> {
    rx: Vec<mpsc::Receiver<T>>,
    next: usize,
}

impl<T> Iterator for Prefetch<T> {
    type Item = T;
    /// The next batch; `None` when the keys are used up or a worker stopped.
    fn next(&mut self) -> Option<T> {
        let r = self.rx.get(self.next % self.rx.len().max(1))?.recv().ok();
        self.next += 1;
        r
    }
}

pub fn prefetch<T: Send + 'static>(
    workers: usize,
    keys: Vec<u64>,
    make: impl Fn(u64) -> T + Send + Clone + 'static,
) -> Prefetch<T> {
    let w = workers.max(1);
    let keys = std::sync::Arc::new(keys);
    let rx = (0..w)
        .map(|wi| {
            let (tx, rx) = mpsc::sync_channel(2);
            let (make, keys) = (make.clone(), keys.clone());
            std::thread::spawn(move || {
                for &k in keys.iter().skip(wi).step_by(w) {
                    if tx.send(make(k)).is_err() {
                        return;
                    }
                }
            });
            rx
        })
        .collect();
    Prefetch { rx, next: 0 }
}

/// `<run>/metrics.jsonl`, one JSON event per line, appended (a resumed run continues the file).
pub struct MetricsLog(std::fs::File, std::path::PathBuf);

impl MetricsLog {
    pub fn open(run_dir: &Path) -> data::Result<MetricsLog> {
        let p = run_dir.join("metrics.jsonl");
        Ok(MetricsLog(
            std::fs::OpenOptions::new().create(true).append(true).open(&p).map_err(|e| data::DataError::io(&p, e))?,
            p,
        ))
    }
    /// Append one event and flush it; a failed write (a full disk) stops the run with the file
    /// named instead of losing metrics silently.
    pub fn write(&mut self, e: &impl serde::Serialize) -> data::Result<()> {
        use std::io::Write;
        let line = serde_json::to_string(e).map_err(|err| data::DataError::invalid(&self.1, err.to_string()))?;
        writeln!(self.0, "{line}").and_then(|_| self.0.flush()).map_err(|err| data::DataError::io(&self.1, err))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefetch_returns_the_keys_batches_in_key_order_over_any_worker_count() {
        for workers in [1, 2, 3, 7] {
            let mut p = prefetch(workers, vec![5, 1, 9, 2, 8], |k| k * 10);
            let got: Vec<u64> = p.by_ref().collect();
            assert_eq!(got, vec![50, 10, 90, 20, 80], "{workers} workers");
        }
    }

    #[test]
    fn the_cadence_logs_evaluates_and_checkpoints_on_its_intervals_and_at_the_ends() {
        let run = RunSection {
            name: "t".into(),
            out_dir: "runs".into(),
            seed: 0,
            steps: 10,
            accum_steps: 1,
            eval_every: 0,
            log_every: 3,
            checkpoint_every: 4,
            devices: 1,
        };
        // This invocation stops at step 6 (`--stop-after 6`).
        let c = run.cadence(6);
        let at = |f: &dyn Fn(u64) -> bool| (1..=10).filter(|&s| f(s)).collect::<Vec<_>>();
        assert_eq!(at(&|s| c.logs(s)), vec![3, 6, 9]);
        assert_eq!(at(&|s| c.evaluates(s)), vec![10], "eval_every = 0: only the last step of the run");
        assert_eq!(at(&|s| c.checkpoints(s)), vec![4, 6, 8, 10]);
    }
}
