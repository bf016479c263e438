//! The binary's side of training across processes: torchrun's variables (or flags) into a
//! `train::dist::World`, and the progress bar that only rank 0 shows.

use anyhow::Result;

/// Training across processes (`train recon|videogen`): torchrun's variables, or the flags.
#[derive(clap::Args)]
pub struct DistArgs {
    /// Processes in the run, one per device.
    #[arg(long, env = "WORLD_SIZE", default_value_t = 1)]
    pub world_size: usize,
    /// This process's rank (0 writes the run's files and is the all-reduce hub).
    #[arg(long, env = "RANK", default_value_t = 0)]
    rank: usize,
    /// Rank 0's host.
    #[arg(long, env = "MASTER_ADDR", default_value = "127.0.0.1")]
    master_addr: String,
    /// The port rank 0 listens on for the other ranks.
    #[arg(long, env = "MASTER_PORT", default_value_t = 29500)]
    master_port: u16,
    /// Seconds a rank waits for the others in one collective call before it stops with an error.
    #[arg(long, env = "R2E_DIST_TIMEOUT", default_value_t = 900)]
    dist_timeout: u64,
}

impl DistArgs {
    fn world(&self) -> train::dist::World {
        train::dist::World {
            size: self.world_size,
            rank: self.rank,
            master_addr: self.master_addr.clone(),
            master_port: self.master_port,
            timeout: std::time::Duration::from_secs(self.dist_timeout),
        }
    }

    /// Set the process's world for the training loops.
    pub fn init(&self) -> Result<()> {
        let w = self.world();
        if w.size > 1 {
            tracing::info!(
                "rank {} of {}: rank 0 (the all-reduce hub) at {}:{}",
                w.rank,
                w.size,
                w.master_addr,
                w.master_port
            );
        }
        Ok(train::dist::init(w)?)
    }
}

/// A progress bar on rank 0 only (the other ranks of a multi-process run stay quiet).
pub fn steps_bar(steps: u64) -> indicatif::ProgressBar {
    if !train::dist::world().is_main() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30} {pos}/{len} steps  {msg}  [{elapsed_precise} < {eta_precise}]",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}
