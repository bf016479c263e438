//! `infer reproduce --what …`: one command per results table of the docs. Each study is a list
//! of steps — the same commands the docs show (`infer synth`, `infer run`, `train policy`, …),
//! run as child processes with fixed seeds — whose outputs are kept in a cache outside the
//! clone (`--cache`, default `$R2E_CACHE` or `~/.cache/r2e2r/reproduce`). A step whose output
//! exists is skipped and an interrupted one resumes, so the same command rebuilds whatever is
//! missing; then the table is written as Markdown + CSV + PNG under `--docs`
//! (`docs/results/`).

mod chart;
mod edit_study;
mod geometry_study;
mod policy;
mod video_study;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum What {
    /// The policy table (docs/policy.md): scripted vs generated demonstrations in closed loop.
    Policy,
    /// The geometry ablation (docs/recon.md): hybrid vs sim-only vs real-only Metric-VGGT.
    Geometry,
    /// The editing ablations (docs/edit.md): edited depth against the re-rendered truth.
    Edit,
    /// The video condition study (docs/videogen.md): each condition ablated, held-out PSNR/SSIM.
    Video,
    /// Every study this command knows.
    All,
}

#[derive(clap::Args)]
pub struct ReproduceArgs {
    #[arg(long, value_enum)]
    pub what: What,
    /// The study's data, runs and logs (reused and resumed; keep it outside the clone).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Where the tables and figures are written.
    #[arg(long, default_value = "docs/results")]
    pub docs: PathBuf,
    /// The repository's `configs/` folder.
    #[arg(long, default_value = "configs")]
    pub configs: PathBuf,
    /// Only these rows (`scripted_<N>`, `model_<k>x<N>`, `render_<k>x<N>`); default: the table's.
    #[arg(long, value_delimiter = ',')]
    pub rows: Vec<String>,
    /// Policy table: keep the rows of the existing `<docs>/policy.csv` that this run does not
    /// make (this run's rows replace theirs; the table keeps the study's row order).
    #[arg(long)]
    pub merge: bool,
    /// Evaluation layouts per row.
    #[arg(long, default_value_t = 50)]
    pub layouts: usize,
    /// Policy training steps (default: the policy config's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Episode length limit in closed loop (30 fps steps).
    #[arg(long, default_value_t = 240)]
    pub max_steps: usize,
    /// The editing study's source: frames (the docs' table: 480) …
    #[arg(long, default_value_t = 480)]
    pub edit_frames: usize,
    /// … and width, height (the docs' table: 518 294, the authors' size).
    #[arg(long, num_args = 2, default_values_t = [518, 294])]
    pub edit_size: Vec<u32>,
    #[command(flatten)]
    pub video: VideoStudyArgs,
    /// The geometry study's training steps per recipe (the docs' table: 600) …
    #[arg(long, default_value_t = 600)]
    pub geometry_steps: usize,
    /// … and frames per synthetic episode (≥ 60).
    #[arg(long, default_value_t = 60)]
    pub geometry_frames: usize,
}

/// The video study's size (defaults: the docs' study, ~65 min per run on 2 cores).
#[derive(clap::Args)]
pub struct VideoStudyArgs {
    /// Training steps per run.
    #[arg(long, default_value_t = 1600)]
    pub video_steps: usize,
    /// Training seeds (each run is repeated per seed).
    #[arg(long, value_delimiter = ',', default_values_t = [42, 43, 44])]
    pub video_seeds: Vec<u64>,
    /// Only these runs (full, no_depth, no_canny, no_action, no_rays, no_dropout).
    #[arg(long, value_delimiter = ',')]
    pub video_runs: Vec<String>,
    /// Training episodes (seed 21) and held-out episodes (seed 977) …
    #[arg(long, default_value_t = 32)]
    pub video_train_episodes: usize,
    #[arg(long, default_value_t = 4)]
    pub video_heldout: usize,
    /// … of this many frames (96×72).
    #[arg(long, default_value_t = 120)]
    pub video_frames: usize,
    /// Generate (and score) only the first frames of each held-out episode (default: all).
    #[arg(long)]
    pub video_max_frames: Option<usize>,
}

pub fn run(a: ReproduceArgs) -> Result<()> {
    let cache = match &a.cache {
        Some(c) => c.clone(),
        None => default_cache()?,
    };
    anyhow::ensure!(
        a.configs.join("policy").is_dir() && a.configs.join("infer").is_dir(),
        "{}: not the repository's configs/ folder (run from the repository root, or give --configs)",
        a.configs.display()
    );
    let tools = Tools::find(a.what != What::Edit)?;
    if matches!(a.what, What::Geometry | What::All) {
        geometry_study::run(&a, &cache, &tools)?;
    }
    if matches!(a.what, What::Edit | What::All) {
        edit_study::run(&a, &cache, &tools)?;
    }
    if matches!(a.what, What::Video | What::All) {
        video_study::run(&a, &cache, &tools)?;
    }
    if matches!(a.what, What::Policy | What::All) {
        policy::run(&a, &cache, &tools)?;
    }
    Ok(())
}

fn default_cache() -> Result<PathBuf> {
    if let Some(c) = std::env::var_os("R2E_CACHE") {
        return Ok(PathBuf::from(c).join("reproduce"));
    }
    let home = std::env::var_os("HOME").context("neither --cache, R2E_CACHE nor HOME is set")?;
    Ok(PathBuf::from(home).join(".cache/r2e2r/reproduce"))
}

/// The binaries the steps run: this `infer` and the `train` built next to it.
pub struct Tools {
    pub infer: PathBuf,
    pub train: PathBuf,
}

impl Tools {
    /// `needs_train`: the study trains a network (all but the editing ablations).
    fn find(needs_train: bool) -> Result<Tools> {
        let infer = std::env::current_exe().context("locating the infer binary")?;
        let train = infer.with_file_name(format!("train{}", std::env::consts::EXE_SUFFIX));
        anyhow::ensure!(
            train.is_file() || !needs_train,
            "{}: the `train` binary is not built next to infer; build both with \
             `cargo build --release -p r2e2r-edit -p r2e2r-train`",
            train.display()
        );
        Ok(Tools { infer, train })
    }
}

/// One step: a command and the file whose existence says it is done.
pub struct Step {
    pub name: String,
    pub done: PathBuf,
    /// `done` is a marker this runner writes after the command succeeds (for commands that
    /// write no final file of their own).
    pub touch: bool,
    /// An output folder the command cannot continue: removed first when the step is not done
    /// (what an interrupted run left).
    pub fresh: Option<PathBuf>,
    pub program: PathBuf,
    pub args: Vec<String>,
}

/// Run `step` unless its output exists; its output goes to `<logs>/<name>.log`. Returns the
/// wall seconds spent now (0 when skipped).
pub fn run_step(step: &Step, logs: &Path, bar: &ProgressBar) -> Result<f64> {
    if step.done.exists() {
        return Ok(0.0);
    }
    if let Some(f) = step.fresh.as_ref().filter(|f| f.exists()) {
        std::fs::remove_dir_all(f)
            .with_context(|| format!("removing {} (left by an interrupted step)", f.display()))?;
    }
    std::fs::create_dir_all(logs).with_context(|| format!("creating {}", logs.display()))?;
    let log_path = logs.join(format!("{}.log", step.name));
    let mut log = std::fs::File::create(&log_path).with_context(|| format!("creating {}", log_path.display()))?;
    use std::io::Write;
    writeln!(log, "$ {} {}", step.program.display(), step.args.join(" "))?;
    bar.set_message(format!("{} …", step.name));
    let t = Instant::now();
    let mut child = Command::new(&step.program)
        .args(&step.args)
        .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {}", step.program.display()))?;
    let out = child.stdout.take().context("child stdout")?;
    let err = child.stderr.take().context("child stderr")?;
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let tx2 = tx.clone();
    let a =
        std::thread::spawn(move || BufReader::new(out).lines().map_while(|l| l.ok()).for_each(|l| drop(tx.send(l))));
    let b =
        std::thread::spawn(move || BufReader::new(err).lines().map_while(|l| l.ok()).for_each(|l| drop(tx2.send(l))));
    let mut tail = std::collections::VecDeque::new();
    for line in rx {
        writeln!(log, "{line}")?;
        let plain = strip_ansi(&line);
        bar.set_message(format!("{}: {}", step.name, plain.chars().take(90).collect::<String>()));
        tail.push_back(plain);
        if tail.len() > 12 {
            tail.pop_front();
        }
    }
    let _ = (a.join(), b.join());
    let status = child.wait().context("waiting for the step")?;
    if !status.success() {
        anyhow::bail!(
            "step `{}` failed ({status}); its log is {}:\n{}",
            step.name,
            log_path.display(),
            tail.into_iter().collect::<Vec<_>>().join("\n")
        );
    }
    if step.touch {
        write_doc(&step.done, b"done\n")?;
    }
    anyhow::ensure!(
        step.done.exists(),
        "step `{}` finished without writing {} (log {})",
        step.name,
        step.done.display(),
        log_path.display()
    );
    Ok(t.elapsed().as_secs_f64())
}

fn strip_ansi(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut esc = false;
    for c in s.chars() {
        match (esc, c) {
            (false, '\u{1b}') => esc = true,
            (true, c) if c.is_ascii_alphabetic() => esc = false,
            (true, _) => {}
            (false, c) => out.push(c),
        }
    }
    out
}

/// A study's steps: its cache folder, the steps bar and the wall seconds of each step made
/// (`seconds.json`, kept across invocations).
pub struct Runner {
    pub dir: PathBuf,
    pub bar: ProgressBar,
    pub seconds: std::collections::BTreeMap<String, f64>,
}

impl Runner {
    pub fn new(dir: PathBuf, steps: usize) -> Result<Runner> {
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let seconds = data::atomic::read_json(&dir.join("seconds.json")).unwrap_or_default();
        Ok(Runner { dir, bar: steps_bar(steps), seconds })
    }

    pub fn run(&mut self, s: Step) -> Result<()> {
        let t = run_step(&s, &self.dir.join("logs"), &self.bar)?;
        if t > 0.0 {
            self.seconds.insert(s.name.clone(), t);
            data::atomic::write_json(&self.dir.join("seconds.json"), &self.seconds)?;
        }
        self.bar.inc(1);
        Ok(())
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// The steps' bar: one tick per step, the running step and its last output line as message.
pub fn steps_bar(n: usize) -> ProgressBar {
    let b = ProgressBar::new(n as u64);
    b.set_style(
        ProgressStyle::with_template("{spinner} reproduce [{bar:30}] {pos}/{len} steps [{elapsed_precise}] {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    b.enable_steady_tick(std::time::Duration::from_millis(200));
    b
}

/// Write `bytes` to `path` via a temporary name.
pub fn write_doc(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    Ok(data::atomic::write_bytes(path, bytes)?)
}

#[cfg(test)]
mod tests {
    #[test]
    fn ansi_codes_are_stripped() {
        assert_eq!(super::strip_ansi("\u{1b}[2m2026\u{1b}[0m \u{1b}[32m INFO\u{1b}[0m x"), "2026  INFO x");
    }
}
