//! `train bench`: the benchmark tables (backend matmul / ViT block, VGGT forward and training
//! step side by side with PyTorch, the VGGT-1B bf16 forward, the DiT via `bench_dit`).

use crate::bench_dit;
use anyhow::{Context, Result};
use data::config::load;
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

/// One VGGT benchmark case: name, config, views, H, W, and what the PyTorch twin calls it.
struct VggtCase {
    name: String,
    cfg: models::vggt::VggtConfig,
    shape: (usize, usize, usize),
    torch_arg: String,
}

fn vggt_cases() -> Result<Vec<VggtCase>> {
    use models::vggt::VggtConfig;
    let mut cases =
        vec![VggtCase { name: "tiny".into(), cfg: VggtConfig::tiny(), shape: (3, 56, 56), torch_arg: "tiny".into() }];
    // Every `vggt_*` fixture under R2E_FIXTURES, at its own input size.
    let root = PathBuf::from(std::env::var("R2E_FIXTURES").unwrap_or_else(|_| "../shared/fixtures".into()));
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&root)
        .map(|r| {
            r.flatten()
                .map(|e| e.path())
                .filter(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("vggt_")))
                .collect()
        })
        .unwrap_or_default();
    dirs.sort();
    for d in dirs {
        let file = d.join("config.json");
        let cfg = VggtConfig::from_reference_file(&file)?;
        let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&file)?)?;
        let dims: Vec<usize> = j["inputs"]["images"]
            .as_array()
            .and_then(|a| a.iter().map(|x| x.as_u64().map(|x| x as usize)).collect())
            .with_context(|| format!("{}: inputs.images", file.display()))?;
        anyhow::ensure!(dims.len() == 4, "{}: inputs.images must be [S, 3, H, W]", file.display());
        cases.push(VggtCase {
            name: format!("fixture {}", d.file_name().unwrap_or_default().to_string_lossy()),
            cfg,
            shape: (dims[0], dims[2], dims[3]),
            torch_arg: d.display().to_string(),
        });
    }
    cases.push(VggtCase {
        name: "mid (384-d, 12 deep)".into(),
        cfg: VggtConfig::mid(),
        shape: (3, 294, 518),
        torch_arg: "mid".into(),
    });
    Ok(cases)
}

/// Run our PyTorch twin (`scripts/torch_vggt.py`) for one case, or with `upstream` (a checkout)
/// upstream's model code (`scripts/upstream_vggt.py`): (fwd ms, fwd+bwd ms).
fn torch_vggt(python: &str, case: &VggtCase, upstream: Option<&str>) -> Result<(f64, f64)> {
    let name = if upstream.is_some() { "upstream_vggt.py" } else { "torch_vggt.py" };
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts").join(name);
    let (s, h, w) = case.shape;
    let reps = bench::reps_for(s, h, w, 2).to_string();
    let out = bench::torch_command(python)
        .arg(&script)
        .args(upstream.map(|r| vec!["--repo", r]).unwrap_or_default())
        .args([
            "--bench",
            &case.torch_arg,
            "--views",
            &s.to_string(),
            "--h",
            &h.to_string(),
            "--w",
            &w.to_string(),
            "--reps",
            &reps,
            "--threads",
        ])
        .arg(std::thread::available_parallelism().map_or(1, |n| n.get()).to_string())
        .output()
        .with_context(|| format!("running {python} {}", script.display()))?;
    anyhow::ensure!(out.status.success(), "{}: {}", script.display(), String::from_utf8_lossy(&out.stderr));
    let line = String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or_default().to_string();
    let j: serde_json::Value = serde_json::from_str(&line).with_context(|| format!("torch twin printed {line:?}"))?;
    Ok((j["fwd_ms"].as_f64().unwrap_or(f64::NAN), j["fwd_bwd_ms"].as_f64().unwrap_or(f64::NAN)))
}

fn bench_vggt(torch: Option<&str>, upstream: Option<&str>, only: &str) -> Result<()> {
    use models::backend::{Inner, NAME, Train, device};
    let dev = device::<Inner>();
    // This machine's FP32 peak, measured (`--what gemm` prints it and the matmuls against it).
    let peak = crate::bench_peak::fp32_peak_gflops();
    print!(
        "| backend | config | views × H×W | fwd ms | fwd peak MiB | transformer GFLOP/s (% of the measured {peak:.0}) | fwd+bwd ms | fwd+bwd peak MiB |"
    );
    if torch.is_some() {
        print!(" PyTorch fwd ms | PyTorch fwd+bwd ms | ratio fwd | ratio fwd+bwd |");
    }
    if upstream.is_some() {
        print!(" upstream fwd ms | upstream fwd+bwd ms | ratio fwd, faster PyTorch | ratio fwd+bwd, faster PyTorch |");
    }
    println!();
    let cols = if torch.is_some() { "---|---|---|---|" } else { "" };
    println!("|---|---|---|---|---|---|---|---|{cols}{}", if upstream.is_some() { cols } else { "" });
    let cases: Vec<VggtCase> = vggt_cases()?.into_iter().filter(|c| c.name.starts_with(only)).collect();
    anyhow::ensure!(!cases.is_empty(), "--what vggt:{only}: no case named so (tiny, fixture …, mid)");
    for case in cases {
        let (s, h, w) = case.shape;
        let m = case.cfg.init::<Inner>(&dev);
        let (f_ms, f_mib) = bench::vggt_forward(&m, s, h, w, &dev);
        drop(m);
        let gf = bench::vggt_transformer_flops(&case.cfg, s, h, w) / (f_ms / 1e3) / 1e9;
        let mt = case.cfg.init::<Train>(&dev);
        let (b_ms, b_mib) = bench::vggt_forward_backward(&mt, s, h, w, &dev);
        drop(mt);
        print!(
            "| {NAME} | {} | {s} × {h}×{w} | {f_ms:.0} | {f_mib:.0} | {gf:.1} ({:.0} %) | {b_ms:.0} | {b_mib:.0} |",
            case.name,
            100.0 * gf / peak
        );
        if let Some(py) = torch {
            let (tf, tb) = torch_vggt(py, &case, None)?;
            print!(" {tf:.0} | {tb:.0} | {:.2} | {:.2} |", f_ms / tf, b_ms / tb);
            // Upstream builds its DINO from ViT-S (384-d) up: only the mid config compares.
            match upstream.filter(|_| case.torch_arg == "mid") {
                Some(dir) => {
                    let (uf, ub) = torch_vggt(py, &case, Some(dir))?;
                    print!(" {uf:.0} | {ub:.0} | {:.2} | {:.2} |", f_ms / tf.min(uf), b_ms / tb.min(ub));
                }
                None if upstream.is_some() => print!(" – | – | – | – |"),
                None => {}
            }
        }
        println!();
    }
    println!();
    Ok(())
}

/// Samples/s and peak memory of one `train recon` step (hybrid loss, AdamW, batch of one
/// 3-view sample), tiny and mid, with the PyTorch twin's step beside it.
/// `recon-step[:PRESET]`: the tiny and mid rows, or only `PRESET`'s.
fn bench_recon_step(torch: Option<&str>, only: Option<&str>) -> Result<()> {
    use models::backend::{NAME, Train, device};
    let dev = device::<Train>();
    let base: train::recon::config::ReconConfig = load(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../configs/recon/synth_tiny.toml"),
        &["optim.bf16=false".into()],
    )?
    .parse()?;
    println!(
        "| backend | config | views × H×W | step ms | samples/s | peak MiB |{}",
        if torch.is_some() { " PyTorch step ms | burn/PyTorch |" } else { "" }
    );
    println!("|---|---|---|---|---|---|{}", if torch.is_some() { "---|---|" } else { "" });
    let rows = [("tiny", (3, 168, 224)), ("mid", (3, 294, 518))];
    anyhow::ensure!(
        only.is_none_or(|p| rows.iter().any(|r| r.0 == p)),
        "recon-step:{}: the rows are tiny and mid",
        only.unwrap_or_default()
    );
    let mut phase_rows = vec![];
    for (preset, (s, h, w)) in rows.into_iter().filter(|r| only.is_none_or(|p| p == r.0)) {
        let mut cfg = base.clone();
        cfg.model.preset = preset.into();
        let model = train::recon::trainer::build_model::<Train>(&cfg, &dev)?;
        let mut opt = train::recon::trainer::optimizer::<Train>(&cfg);
        let sched = train::optim::Schedule { total: 100, warmup: 0, min_lr: 0.0 };
        let batch = bench::random_recon_batch(1, s, h, w);
        let mut m = Some(model);
        let mut step = || -> Result<[f64; 4]> {
            let (g, _, ph) = train::recon::trainer::micro_step_timed(
                m.as_ref().expect("the model is put back after each step"),
                &batch,
                &cfg,
                &dev,
            )?;
            let t = std::time::Instant::now();
            let (nm, _) = opt.step(&sched, m.take().expect("the model is put back after each step"), g);
            m = Some(nm);
            let ms = |d: std::time::Duration| 1e3 * d.as_secs_f64();
            Ok([ms(ph.forward), ms(ph.loss), ms(ph.backward), ms(t.elapsed())])
        };
        step()?;
        bench::reset_peak_rss();
        let reps = bench::reps_override().unwrap_or(if h * w > 100_000 { 2 } else { 5 });
        let (mut times, mut phases) = (vec![], vec![vec![]; 4]);
        for _ in 0..reps {
            let t = std::time::Instant::now();
            let ph = step()?;
            times.push(t.elapsed().as_secs_f64());
            for (v, p) in phases.iter_mut().zip(ph) {
                v.push(p);
            }
        }
        let ms = 1e3 * bench::median(times);
        let ours: Vec<f64> = phases.into_iter().map(bench::median).collect();
        print!("| {NAME} | {preset} | {s} × {h}×{w} | {ms:.0} | {:.2} | {:.0} |", 1e3 / ms, bench::peak_rss_mib());
        let mut theirs = None;
        if let Some(py) = torch {
            let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/torch_vggt.py");
            let out = bench::torch_command(py)
                .arg(&script)
                .args([
                    "--train-step",
                    preset,
                    "--views",
                    &s.to_string(),
                    "--h",
                    &h.to_string(),
                    "--w",
                    &w.to_string(),
                    "--reps",
                    &reps.to_string(),
                ])
                .output()?;
            anyhow::ensure!(out.status.success(), "{}: {}", script.display(), String::from_utf8_lossy(&out.stderr));
            let j: serde_json::Value =
                serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or_default())?;
            let t = j["step_ms"].as_f64().unwrap_or(f64::NAN);
            print!(" {t:.0} | {:.2} |", ms / t);
            theirs = Some(j["parts_ms"].clone());
        }
        println!();
        phase_rows.push((preset, ours, theirs));
    }
    println!();
    print_step_phases(&phase_rows);
    Ok(())
}

/// The phases of the recon-step rows (median ms), PyTorch's beside them when it ran.
fn print_step_phases(rows: &[(&str, Vec<f64>, Option<serde_json::Value>)]) {
    let names = ["forward", "loss", "backward", "optimizer"];
    let torch = rows.iter().any(|r| r.2.is_some());
    println!("| config | phase | ms |{}", if torch { " PyTorch ms | ratio |" } else { "" });
    println!("|---|---|---|{}", if torch { "---|---|" } else { "" });
    for (preset, ours, theirs) in rows {
        for (name, v) in names.iter().zip(ours) {
            print!("| {preset} | {name} | {v:.0} |");
            if let Some(t) = theirs.as_ref().and_then(|j| j[*name].as_f64()) {
                print!(" {t:.0} | {:.2} |", v / t);
            }
            println!();
        }
    }
    println!();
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
