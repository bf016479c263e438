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

/// Batches `first..end` in order, made by `workers` threads (batch k by worker k mod W, at most
/// two ahead each); receive batch k from `rx[k % rx.len()]`. `make(k)` must depend only on k
/// (and its captures), so a resumed run draws the batches of the uninterrupted one.
pub fn prefetch<T: Send + 'static>(
    workers: usize,
    first: u64,
    end: u64,
    make: impl Fn(u64) -> T + Send + Clone + 'static,
) -> Vec<mpsc::Receiver<T>> {
    let w = workers.max(1) as u64;
    (0..w)
        .map(|wi| {
            let (tx, rx) = mpsc::sync_channel(2);
            let make = make.clone();
            std::thread::spawn(move || {
                let mut k = first + (wi + w - first % w) % w;
                while k < end {
                    if tx.send(make(k)).is_err() {
                        return;
                    }
                    k += w;
                }
            });
            rx
        })
        .collect()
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
