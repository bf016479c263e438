//! Plumbing shared by the training loops: batches prepared ahead by worker threads, and the
//! append-only `metrics.jsonl`.

use std::path::Path;
use std::sync::mpsc;

/// Batches `first..end` in order, made by `workers` threads (batch k by worker k mod W, at most
/// two ahead each); receive batch k from `rx[k % rx.len()]`. `make(k)` must depend only on k
/// (and its captures), so a resumed run draws the batches of the uninterrupted one.
pub fn prefetch<T: Send + 'static>(workers: usize, first: u64, end: u64, make: impl Fn(u64) -> T + Send + Clone + 'static) -> Vec<mpsc::Receiver<T>> {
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
        Ok(MetricsLog(std::fs::OpenOptions::new().create(true).append(true).open(&p).map_err(|e| data::DataError::io(&p, e))?, p))
    }
    /// Append one event and flush it; a failed write (a full disk) stops the run with the file
    /// named instead of losing metrics silently.
    pub fn write(&mut self, e: &impl serde::Serialize) -> data::Result<()> {
        use std::io::Write;
        let line = serde_json::to_string(e).map_err(|err| data::DataError::invalid(&self.1, err.to_string()))?;
        writeln!(self.0, "{line}").and_then(|_| self.0.flush()).map_err(|err| data::DataError::io(&self.1, err))
    }
}
