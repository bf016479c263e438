//! `train bench --what vggt…|recon-step…`: the VGGT forward and forward+backward and the recon
//! training step beside the PyTorch twin (and upstream's VGGT on the mid config).
//!
//! With `--torch`, the small cases run in alternated rounds (ours, then PyTorch's; 3 by default,
//! `R2E_BENCH_ROUNDS` sets it, the mid ones 1) and each side's figure is the median of its
//! rounds: this machine's speed swings by up to 2× within minutes, and a table's ratio should
//! not hang on which side met a slow minute.

use anyhow::{Context, Result};
use data::config::load;
use std::path::PathBuf;
use train::bench;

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

pub(crate) fn bench_vggt(torch: Option<&str>, upstream: Option<&str>, only: &str) -> Result<()> {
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
    let mut rounds_run = 1;
    for case in cases {
        let (s, h, w) = case.shape;
        let rounds = if torch.is_some() { bench::rounds(s * h * w <= 300_000) } else { 1 };
        rounds_run = rounds_run.max(rounds);
        let (mut ours, mut theirs, mut mib) = (vec![], vec![], (0f64, 0f64));
        for _ in 0..rounds {
            let m = case.cfg.init::<Inner>(&dev);
            let (f_ms, f_mib) = bench::vggt_forward(&m, s, h, w, &dev);
            drop(m);
            let mt = case.cfg.init::<Train>(&dev);
            let (b_ms, b_mib) = bench::vggt_forward_backward(&mt, s, h, w, &dev);
            drop(mt);
            ours.push((f_ms, b_ms));
            mib = (mib.0.max(f_mib), mib.1.max(b_mib));
            if let Some(py) = torch {
                theirs.push(torch_vggt(py, &case, None)?);
            }
        }
        let [f_ms, b_ms, tf, tb] = medians(&ours, &theirs);
        let gf = bench::vggt_transformer_flops(&case.cfg, s, h, w) / (f_ms / 1e3) / 1e9;
        print!(
            "| {NAME} | {} | {s} × {h}×{w} | {f_ms:.0} | {:.0} | {gf:.1} ({:.0} %) | {b_ms:.0} | {:.0} |",
            case.name,
            mib.0,
            100.0 * gf / peak,
            mib.1
        );
        if let Some(py) = torch {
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
    rounds_note(rounds_run);
    Ok(())
}

/// The medians of (ours forward, ours forward+backward) and of PyTorch's, over the rounds (NaN
/// where PyTorch did not run).
fn medians(ours: &[(f64, f64)], theirs: &[(f64, f64)]) -> [f64; 4] {
    let m = |v: &[(f64, f64)], first: bool| {
        let xs: Vec<f64> = v.iter().map(|p| if first { p.0 } else { p.1 }).collect();
        if xs.is_empty() { f64::NAN } else { bench::median(xs) }
    };
    [m(ours, true), m(ours, false), m(theirs, true), m(theirs, false)]
}

/// The line under a table whose figures are medians of alternated rounds.
fn rounds_note(rounds: usize) {
    if rounds > 1 {
        println!("\n(small cases: each figure the median of {rounds} alternated rounds, ours then PyTorch's)");
    }
    println!();
}

/// Samples/s and peak memory of one `train recon` step (hybrid loss, AdamW, batch of one
/// 3-view sample), tiny and mid, with the PyTorch twin's step beside it.
/// `recon-step[:PRESET]`: the tiny and mid rows, or only `PRESET`'s.
pub(crate) fn bench_recon_step(torch: Option<&str>, only: Option<&str>) -> Result<()> {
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
    let (mut phase_rows, mut rounds_run) = (vec![], 1);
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
        let rounds = if torch.is_some() { bench::rounds(h * w <= 100_000) } else { 1 };
        rounds_run = rounds_run.max(rounds);
        // Per round: our step's median ms and phases, then PyTorch's (step ms, phases).
        let (mut ours, mut theirs) = (vec![], vec![]);
        for _ in 0..rounds {
            let (mut times, mut phases) = (vec![], vec![vec![]; 4]);
            for _ in 0..reps {
                let t = std::time::Instant::now();
                let ph = step()?;
                times.push(t.elapsed().as_secs_f64());
                for (v, p) in phases.iter_mut().zip(ph) {
                    v.push(p);
                }
            }
            let mut round = vec![1e3 * bench::median(times)];
            round.extend(phases.into_iter().map(bench::median));
            ours.push(round);
            if let Some(py) = torch {
                theirs.push(torch_step(py, preset, (s, h, w), reps)?);
            }
        }
        let ours: Vec<f64> = (0..5).map(|i| bench::median(ours.iter().map(|r| r[i]).collect())).collect();
        let ms = ours[0];
        print!("| {NAME} | {preset} | {s} × {h}×{w} | {ms:.0} | {:.2} | {:.0} |", 1e3 / ms, bench::peak_rss_mib());
        let theirs = (!theirs.is_empty()).then(|| {
            let t = bench::median(theirs.iter().map(|j| j["step_ms"].as_f64().unwrap_or(f64::NAN)).collect());
            print!(" {t:.0} | {:.2} |", ms / t);
            let part =
                |n: &str| bench::median(theirs.iter().map(|j| j["parts_ms"][n].as_f64().unwrap_or(f64::NAN)).collect());
            serde_json::Value::Object(PHASES.iter().map(|n| (n.to_string(), serde_json::json!(part(n)))).collect())
        });
        println!();
        let ours = ours[1..].to_vec();
        phase_rows.push((preset, ours, theirs));
    }
    rounds_note(rounds_run);
    print_step_phases(&phase_rows);
    Ok(())
}

/// The twin's training step (`scripts/torch_vggt.py --train-step`): its JSON (`step_ms`,
/// `parts_ms` by phase).
fn torch_step(py: &str, preset: &str, (s, h, w): (usize, usize, usize), reps: usize) -> Result<serde_json::Value> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/torch_vggt.py");
    let dims = [s, h, w, reps].map(|v| v.to_string());
    let out = bench::torch_command(py)
        .arg(&script)
        .args(["--train-step", preset, "--views", &dims[0], "--h", &dims[1], "--w", &dims[2], "--reps", &dims[3]])
        .output()?;
    anyhow::ensure!(out.status.success(), "{}: {}", script.display(), String::from_utf8_lossy(&out.stderr));
    Ok(serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or_default())?)
}

/// The recon step's phases, as the twin's JSON names them.
const PHASES: [&str; 4] = ["forward", "loss", "backward", "optimizer"];

/// The phases of the recon-step rows (median ms), PyTorch's beside them when it ran.
fn print_step_phases(rows: &[(&str, Vec<f64>, Option<serde_json::Value>)]) {
    let names = PHASES;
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
