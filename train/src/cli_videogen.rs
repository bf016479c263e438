//! `train videogen`: the loop of `train::videogen::trainer` with a progress bar; the trained
//! DiT (its EMA when kept) is written as `model.bpk` (with `prompt.safetensors` beside it, read by `infer videogen`).

use anyhow::Result;
use data::config::Loaded;
use std::path::Path;
use train::videogen::config::VideogenConfig;

pub fn run_videogen(cfg: &VideogenConfig, loaded: &Loaded, dir: &Path, resume: bool) -> Result<()> {
    use models::backend::{NAME, Train, device};
    use train::videogen::trainer::{Event, train};
    let resolved = loaded.resolved();
    tracing::info!("backend `{NAME}`, run folder {}", dir.display());
    let bar = crate::cli_dist::steps_bar(cfg.run.steps as u64);
    let mut on = |e: &Event| match e {
        Event::Start { first_step, train_episodes, val_episodes, parameters, .. } => {
            bar.set_position(*first_step);
            tracing::info!("{train_episodes} training / {val_episodes} held-out episodes, {parameters} parameters");
        }
        Event::Log { msg } => bar.println(msg),
        Event::Step { step, loss, lr, samples_per_s, .. } => {
            bar.set_position(*step);
            bar.set_message(format!("loss {loss:.4}  lr {lr:.2e}  {samples_per_s:.2} samples/s"));
        }
        Event::Eval { step, psnr, ssim, video } => bar.println(format!(
            "step {step} held-out first chunk: PSNR {psnr:.2} dB  SSIM {ssim:.4}  ({})",
            video.display()
        )),
        Event::Checkpoint { dir, .. } => bar.println(format!("checkpoint {}", dir.display())),
    };
    let out = train::<Train>(cfg, &resolved, dir, resume, None, &device::<Train>(), &mut on)?;
    bar.finish();
    if !::train::dist::world().is_main() {
        return Ok(());
    }
    // The weights generation uses (the EMA when `optim.ema_decay` keeps one).
    models::import::save_burnpack(&out.sampling(), &dir.join("model.bpk"))?;
    let png = dir.join("metrics.png");
    train::plot::plot_videogen_metrics(&dir.join("metrics.jsonl"), &png)?;
    tracing::info!("wrote {} and {}", dir.join("model.bpk").display(), png.display());
    Ok(())
}
