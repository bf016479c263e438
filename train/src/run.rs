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
