//! `train bench`: the benchmark tables (backend matmul / ViT block, VGGT forward and training
//! step side by side with PyTorch, the VGGT-1B bf16 forward, the DiT via `bench_dit`).

use crate::bench_dit;
use crate::cli_bench_vggt::{bench_recon_step, bench_vggt};
use anyhow::{Context, Result};
use std::path::PathBuf;
use train::bench;

pub(crate) fn run_bench(
    what: &str,
    tokens: &str,
    frames: usize,
    torch: Option<&str>,
    upstream_vggt: Option<&str>,
) -> Result<()> {
    use models::backend::{Inner, NAME, Train, device};
    let what: Vec<&str> = what.split(',').map(str::trim).collect();
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let torch_malloc = bench::torch_preload().map_or("its defaults".into(), |l| format!("LD_PRELOAD={l}"));
    let malloc = format!("malloc: {} (PyTorch: {torch_malloc})", models::backend::allocator());
    match models::nn::host::tch_gemm_note() {
        Some(note) => {
            let spin = std::env::var("GOMP_SPINCOUNT")
                .map_or("libgomp's default spin".into(), |v| format!("GOMP_SPINCOUNT={v}"));
            println!("machine: {threads} threads; backend `{NAME}`; {note}; {spin}; {malloc}\n")
        }
        None => println!("machine: {threads} threads; backend `{NAME}`; {malloc}\n"),
    }
    if what.contains(&"backend") {
        let dev = device::<Inner>();
        println!(
            "| backend | matmul 1024³ f32 GFLOP/s | ViT block (384-d, 6 heads) | tokens | fwd ms | fwd fused ms | fwd+bwd ms | fwd+bwd fused ms |"
        );
        println!("|---|---|---|---|---|---|---|---|");
        let g = bench::matmul_gflops::<Inner>(&dev, 1024);
        for t in tokens.split(',') {
            let t: usize = t.trim().parse().context("--tokens must be integers")?;
            let f = bench::block_fwd_ms::<Inner>(&dev, t, false);
            let ff = bench::block_fwd_ms::<Inner>(&dev, t, true);
            let b = bench::block_fwd_bwd_ms::<Train>(&dev, t, false);
            let bf = bench::block_fwd_bwd_ms::<Train>(&dev, t, true);
            println!("| {NAME} | {g:.1} | pre-norm, exact GELU | {t} | {f:.0} | {ff:.0} | {b:.0} | {bf:.0} |");
        }
        println!();
    }
    if what.contains(&"gemm-bf16") {
        crate::bench_peak::table_bf16(torch)?;
    }
    if what.contains(&"gemm") {
        crate::bench_peak::table::<Inner>(&device::<Inner>(), NAME, torch)?;
    }
    if what.contains(&"dit") {
        bench_dit::bench_dit(torch)?;
    }
    if let Some(l) = what.iter().find_map(|w| w.strip_prefix("dit-2b-memory")) {
        // `dit-2b-memory:L` (bf16 where the backend has it) or `dit-2b-memory-f32:L`.
        let (f32_only, l) = match l.strip_prefix("-f32") {
            Some(rest) => (true, rest),
            None => (false, l),
        };
        bench_dit::bench_2b_memory(l.trim_start_matches(':').parse().unwrap_or(28), f32_only)?;
    }
    if let Some(spec) = what.iter().find_map(|w| w.strip_prefix("dit-train-memory-row")) {
        return crate::bench_dit_memory::row(spec);
    }
    if let Some(spec) = what.iter().find_map(|w| w.strip_prefix("dit-train-memory")) {
        crate::bench_dit_memory::table(spec)?;
    }
    // `vggt` runs every case, `vggt:NAME` those whose name starts with NAME (tiny, fixture, mid).
    if let Some(only) = what.iter().find_map(|w| (*w == "vggt").then_some("").or(w.strip_prefix("vggt:"))) {
        anyhow::ensure!(upstream_vggt.is_none() || torch.is_some(), "--upstream-vggt needs --torch PYTHON");
        bench_vggt(torch, upstream_vggt, only)?;
    }
    if let Some(spec) = what.iter().find_map(|w| w.strip_prefix("recon-memory-row")) {
        return crate::bench_recon_memory::row(spec);
    }
    if let Some(spec) = what.iter().find_map(|w| w.strip_prefix("recon-memory")) {
        crate::bench_recon_memory::table(spec)?;
    }
    if let Some(only) = what.iter().find_map(|w| w.strip_prefix("recon-step")) {
        bench_recon_step(torch, only.strip_prefix(':'))?;
    }
    if what.contains(&"vggt-1b-f32") {
        bench_vggt_1b(false, torch.zip(upstream_vggt))?;
    }
    if what.contains(&"vggt-1b-bf16") {
        bench_vggt_1b(true, torch.zip(upstream_vggt))?;
    }
    if what.contains(&"vggt-parts") {
        let dev = device::<Inner>();
        let cfg = models::vggt::VggtConfig::mid();
        let m = cfg.init::<Inner>(&dev);
        println!("| backend | mid VGGT part, 3 × 294×518 | fwd ms |");
        println!("|---|---|---|");
        for (part, ms) in bench::vggt_parts(&m, 3, 294, 518, &dev) {
            println!("| {NAME} | {part} | {ms:.0} |");
        }
        println!();
    }
    if what.contains(&"decode") || what.contains(&"synth") {
        let dir = tempfile::tempdir()?;
        let cfg = data::synth::SynthConfig { frames, ..Default::default() };
        let t0 = std::time::Instant::now();
        let ids = data::synth::generate(dir.path(), &cfg, &|_, _| {})?;
        let synth_s = t0.elapsed().as_secs_f64();
        if what.contains(&"synth") {
            println!(
                "| synthetic world (real flavour, 640×480, 3 views, AV1 + PNG + ground truth) | frames | seconds | episode frames/s | view renders/s |"
            );
            println!("|---|---|---|---|---|");
            println!(
                "| render + encode + write | {frames} | {synth_s:.1} | {:.1} | {:.1} |\n",
                frames as f64 / synth_s,
                3.0 * frames as f64 / synth_s
            );
        }
        if what.contains(&"decode") {
            let vids: Vec<PathBuf> = ["head", "hand_left", "hand_right"]
                .iter()
                .map(|c| dir.path().join(format!("observations/9001/{}/videos/{c}_color.mp4", ids[0])))
                .collect();
            let t0 = std::time::Instant::now();
            let mut n = 0;
            for v in &vids {
                n += data::video::decode_each(v, |_, _| true)?;
            }
            let seq = t0.elapsed().as_secs_f64();
            let t0 = std::time::Instant::now();
            let par: usize = std::thread::scope(|s| {
                let hs: Vec<_> =
                    vids.iter().map(|v| s.spawn(move || data::video::decode_each(v, |_, _| true))).collect();
                hs.into_iter().map(|h| h.join().expect("decode thread").unwrap_or(0)).sum()
            });
            let par_s = t0.elapsed().as_secs_f64();
            println!("| AV1 decode to RGB24 (libdav1d via FFmpeg), 640×480 | frames | seconds | frames/s |");
            println!("|---|---|---|---|");
            println!("| 3 streams one after another | {n} | {seq:.2} | {:.0} |", n as f64 / seq);
            println!("| 3 streams in parallel | {par} | {par_s:.2} | {:.0} |\n", par as f64 / par_s);
        }
    }
    Ok(())
}

/// Upstream's VGGT-1B forward (`scripts/upstream_vggt.py --bench 1b`) in seconds, f32 or bf16
/// (weights and input in bf16), after a warm-up forward.
fn upstream_1b_secs(python: &str, repo: &str, bf16: bool) -> Result<f64> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/upstream_vggt.py");
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).to_string();
    let dtype = if bf16 { "bf16" } else { "f32" };
    let out = bench::torch_command(python)
        .arg(&script)
        .args(["--repo", repo, "--bench", "1b", "--dtype", dtype, "--fwd-only", "--reps", "1", "--threads", &threads])
        .output()
        .with_context(|| format!("running {python} {}", script.display()))?;
    anyhow::ensure!(out.status.success(), "{}: {}", script.display(), String::from_utf8_lossy(&out.stderr));
    let line = String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or_default().to_string();
    let j: serde_json::Value =
        serde_json::from_str(&line).with_context(|| format!("upstream_vggt printed {line:?}"))?;
    j["fwd_ms"].as_f64().map(|ms| ms / 1e3).with_context(|| format!("upstream_vggt printed no fwd_ms: {line}"))
}

/// Peak memory and time of `vggt_1b()` forwards on 3 × 294×518 (random weights), f32 or bf16,
/// with upstream's PyTorch model beside it when given `(python, checkout)`.
fn bench_vggt_1b(bf16: bool, upstream: Option<(&str, &str)>) -> Result<()> {
    use models::backend::{Inner, NAME, device};
    let dev = device::<Inner>();
    if bf16 {
        burn::tensor::set_default_dtypes::<Inner>(&dev, burn::tensor::FloatDType::BF16, burn::tensor::IntDType::I32)
            .map_err(|e| anyhow::anyhow!("backend `{NAME}` cannot default to bf16: {e:?}"))?;
    }
    bench::reset_peak_rss();
    let m = models::vggt::VggtConfig::vggt_1b().init::<Inner>(&dev);
    let x = burn::tensor::Tensor::<Inner, 5>::random(
        [1, 3, 3, 294, 518],
        burn::tensor::Distribution::Uniform(0.0, 1.0),
        &dev,
    );
    let param_mib = (burn::module::Module::num_params(&m) * if bf16 { 2 } else { 4 }) as f64 / (1024.0 * 1024.0);
    // Two forwards, as `scripts/upstream_vggt.py` times PyTorch's after a warm-up one; the peak
    // RSS covers both.
    let mut secs = [0.0; 2];
    for s in &mut secs {
        let t0 = std::time::Instant::now();
        let _ = m.forward(x.clone()).depth.map(|d| d.into_data());
        *s = t0.elapsed().as_secs_f64();
    }
    let peak = bench::peak_rss_mib();
    drop(m);
    let torch = upstream.map(|(py, repo)| upstream_1b_secs(py, repo, bf16)).transpose()?;
    let (ts, ratio) =
        torch.map_or(("–".into(), "–".into()), |t| (format!("{t:.1}"), format!("{:.2}", secs[1] / t)));
    println!(
        "| backend | model | dtype | views × H×W | parameters MiB | forward peak RSS MiB | first forward s | \
         second forward s | upstream PyTorch second forward s | ratio |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    println!(
        "| {NAME} | vggt_1b | {} | 3 × 294×518 | {param_mib:.0} | {peak:.0} | {:.1} | {:.1} | {ts} | {ratio} |\n",
        if bf16 { "bf16" } else { "f32" },
        secs[0],
        secs[1]
    );
    Ok(())
}
