//! The policy table's outputs: `policy.md` (the table, the paper's Table 1 beside it, what
//! holds and what does not), `policy.csv` and `policy.png` (success rates with their 95 %
//! intervals), from each row's `eval.json`.

use super::policy::{EVAL_SEED, Kind, Row, SCENE_SEED, SEED};
use super::write_doc;
use anyhow::{Context, Result};
use data::plot::{line, rect, text};
use image::{Rgb, RgbImage};
use std::collections::BTreeMap;
use std::path::Path;

/// One row's evaluation.
struct Result1 {
    successes: usize,
    layouts: usize,
    grasps: usize,
    lo: f64,
    hi: f64,
}

impl Result1 {
    fn rate(&self) -> f64 {
        self.successes as f64 / self.layouts.max(1) as f64
    }
}

fn read_eval(path: &Path) -> Result<Result1> {
    let v: serde_json::Value = data::atomic::read_json(path)?;
    let n = |k: &str| v[k].as_u64().map(|x| x as usize).with_context(|| format!("{}: no `{k}`", path.display()));
    let w = v["wilson95"].as_array().with_context(|| format!("{}: no `wilson95`", path.display()))?;
    Ok(Result1 {
        successes: n("successes")?,
        layouts: n("layouts")?,
        grasps: n("grasps")?,
        lo: w[0].as_f64().unwrap_or(0.0),
        hi: w[1].as_f64().unwrap_or(1.0),
    })
}

/// The paper's Table 1 (Mug to Basket, Diffusion Policy, real robot, 20 trials) for the rows
/// that have a counterpart there.
fn paper(r: &Row) -> &'static str {
    match (r.kind, r.scripted, r.generated) {
        (Kind::Scripted, 10, 0) => "0/20",
        (Kind::Scripted, 20, 0) => "9/20",
        (Kind::Scripted, 50, 0) => "11/20",
        (Kind::Model, 1, 200) => "13/20",
        (Kind::Model, 2, 200) => "14/20",
        (Kind::Model, 5, 200) => "17/20",
        _ => "–",
    }
}

const CSV_HEADER: &str = "row,kind,scripted,generated,seed,successes,layouts,rate,wilson_lo,wilson_hi,grasps,paper";

/// The rows of an earlier `policy.csv` (what `--merge` keeps).
fn read_csv(path: &Path) -> Result<Vec<(Row, Result1)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {} (--merge)", path.display()))?;
    let mut lines = text.lines();
    let header = lines.next().unwrap_or("");
    anyhow::ensure!(header == CSV_HEADER, "{}: header `{header}`, expected `{CSV_HEADER}`", path.display());
    let parse = |(i, l): (usize, &str)| -> Result<(Row, Result1)> {
        let at = format!("{} line {}", path.display(), i + 2);
        let f: Vec<&str> = l.split(',').collect();
        anyhow::ensure!(f.len() == 12, "{at}: {} fields, expected 12", f.len());
        let int = |k: usize, name: &str| f[k].parse::<usize>().with_context(|| format!("{at}: `{name}` = {:?}", f[k]));
        let float = |k: usize, name: &str| f[k].parse::<f64>().with_context(|| format!("{at}: `{name}` = {:?}", f[k]));
        let res = Result1 {
            successes: int(5, "successes")?,
            layouts: int(6, "layouts")?,
            grasps: int(10, "grasps")?,
            lo: float(8, "wilson_lo")?,
            hi: float(9, "wilson_hi")?,
        };
        anyhow::ensure!(res.successes <= res.layouts, "{at}: {} successes of {} layouts", res.successes, res.layouts);
        let rate = |x: f64| (0.0..=1.0).contains(&x);
        anyhow::ensure!(
            rate(res.lo) && rate(res.hi),
            "{at}: `wilson_lo`, `wilson_hi` = {}, {} (not in 0…1)",
            res.lo,
            res.hi
        );
        Ok((Row::parse(f[0]).with_context(|| at.clone())?, res))
    };
    lines.enumerate().filter(|(_, l)| !l.trim().is_empty()).map(parse).collect()
}

/// This run's rows, and with `merge` the earlier table's other rows, in the study's row order.
fn table_rows(rows: &[Row], dir: &Path, docs: &Path, merge: bool) -> Result<(Vec<(Row, Result1)>, Vec<String>)> {
    let mut all: Vec<(Row, Result1)> = rows
        .iter()
        .map(|r| Ok((r.clone(), read_eval(&dir.join("eval").join(&r.name).join("eval.json"))?)))
        .collect::<Result<_>>()?;
    let mut kept = vec![];
    if merge {
        for (r, x) in read_csv(&docs.join("policy.csv"))? {
            if !rows.iter().any(|q| q.name == r.name) {
                kept.push(r.name.clone());
                all.push((r, x));
            }
        }
    }
    let order = |r: &Row| super::policy::TABLE.iter().position(|t| *t == r.name).unwrap_or(usize::MAX);
    all.sort_by_key(|(r, _)| order(r));
    Ok((all, kept))
}

pub fn write_policy_table(
    rows: &[Row],
    dir: &Path,
    docs: &Path,
    seconds: &BTreeMap<String, f64>,
    merge: bool,
) -> Result<()> {
    let (table, kept) = table_rows(rows, dir, docs, merge)?;
    let (rows, res): (Vec<Row>, Vec<Result1>) = table.into_iter().unzip();
    let pct = |x: f64| format!("{:.0} %", 100.0 * x);
    let mut md = String::from("# The policy table (`infer reproduce --what policy`)\n\n");
    md += &format!(
        "Written by `infer reproduce --what policy` (git {}). One policy recipe \
         (`configs/policy/synth.toml`) per row, trained on that row's demonstrations; each row evaluated \
         in closed loop (`infer policy-eval`) on the same {} layouts (seeds {EVAL_SEED}…) of one workspace \
         (scene seed {SCENE_SEED}); scripted demos `infer synth --seed {SEED} --scene-seed {SCENE_SEED}`, \
         120 frames at 96×72, policy views 64×48; generated rows from `configs/infer/policy_synth.toml`. \
         Intervals: Wilson 95 %. The paper's column is its Table 1 (real robot, 20 trials), where a row \
         has a counterpart. See docs/policy.md for the protocol and the reading.\n\n",
        data::config::git_revision(),
        res.first().map_or(0, |r| r.layouts)
    );
    if !kept.is_empty() {
        md += &format!(
            "Merged (`--merge`): {} kept from the earlier `policy.csv`; the other rows made by this run.\n\n",
            kept.iter().map(|k| format!("`{k}`")).collect::<Vec<_>>().join(", ")
        );
    }
    md += "| row | training demonstrations | successes | rate | 95 % interval | grasps | paper |\n|---|---|---|---|---|---|---|\n";
    let mut csv = format!("{CSV_HEADER}\n");
    for (r, x) in rows.iter().zip(&res) {
        md += &format!(
            "| `{}` | {} | {}/{} | {} | {}–{} | {} | {} |\n",
            r.name,
            r.label(),
            x.successes,
            x.layouts,
            pct(x.rate()),
            pct(x.lo),
            pct(x.hi),
            x.grasps,
            paper(r)
        );
        csv += &format!(
            "{},{:?},{},{},{},{},{},{:.4},{:.4},{:.4},{},{}\n",
            r.name,
            r.kind,
            r.scripted,
            r.generated,
            r.seed,
            x.successes,
            x.layouts,
            x.rate(),
            x.lo,
            x.hi,
            x.grasps,
            paper(r)
        );
    }
    md += "\n![success rates with 95 % intervals](policy.png)\n\n## Comparisons\n\n";
    md += &comparisons(&rows, &res);
    md +=
        "\n## Time per step of this run (wall seconds on the machine that made it)\n\n| step | seconds |\n|---|---|\n";
    for (k, v) in seconds {
        md += &format!("| `{k}` | {v:.0} |\n");
    }
    write_doc(&docs.join("policy.md"), md.as_bytes())?;
    write_doc(&docs.join("policy.csv"), csv.as_bytes())?;
    write_png(&docs.join("policy.png"), &chart(&rows, &res))?;
    println!("{}", md.lines().take(8 + rows.len()).collect::<Vec<_>>().join("\n"));
    Ok(())
}

/// Encode `img` as PNG into `path` (via a temporary name).
pub fn write_png(path: &Path, img: &RgbImage) -> Result<()> {
    let mut bytes = vec![];
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .with_context(|| format!("encoding {}", path.display()))?;
    write_doc(path, &bytes)
}

/// Per row, four bars (arm, objects, uncovered, rest depth MAE) on a log scale 0.1 mm … 3 m.
pub fn region_bars(rows: &[(String, [f64; 4])]) -> RgbImage {
    let (label_w, bar_w, group_h, top) = (150u32, 360u32, 30u32, 34u32);
    let h = top + group_h * rows.len() as u32 + 22;
    let mut img = RgbImage::from_pixel(label_w + bar_w + 20, h, Rgb([255, 255, 255]));
    let colours = [Rgb([90, 90, 90]), Rgb([220, 110, 30]), Rgb([40, 110, 200]), Rgb([80, 170, 80])];
    text(&mut img, 6, 6, "DEPTH MAE PER REGION (LOG)", Rgb([0, 0, 0]));
    for (k, n) in ["ARM", "OBJECTS", "UNCOVERED", "REST"].iter().enumerate() {
        let x = label_w + 90 * k as u32;
        rect(&mut img, (x, 18), (x + 8, 26), colours[k]);
        text(&mut img, x + 11, 19, n, Rgb([0, 0, 0]));
    }
    let (lo, hi) = (1e-4f64.log10(), 3.0f64.log10());
    let x_of = |m: f64| label_w as f64 + ((m.max(1e-4).log10() - lo) / (hi - lo)).clamp(0.0, 1.0) * bar_w as f64;
    for (m, l) in [(1e-3, "1MM"), (1e-2, "1CM"), (1e-1, "10CM"), (1.0, "1M")] {
        let x = x_of(m);
        line(&mut img, (x, top as f64 - 2.0), (x, (h - 18) as f64), Rgb([225, 225, 225]));
        text(&mut img, x as u32 - 6, h - 13, l, Rgb([150, 150, 150]));
    }
    for (i, (name, v)) in rows.iter().enumerate() {
        let y = top + group_h * i as u32;
        text(&mut img, 6, y + 11, &name.replace('_', " "), Rgb([0, 0, 0]));
        for (k, &m) in v.iter().enumerate() {
            let yk = y + 2 + 6 * k as u32;
            rect(&mut img, (label_w, yk), (x_of(m) as u32 + 1, yk + 5), colours[k]);
        }
    }
    img
}

/// One horizontal bar per row, scaled from 1 below the smallest value to 1 above the largest.
pub fn value_bars(title: &str, rows: &[(String, f64)]) -> RgbImage {
    let (label_w, bar_w, row_h, top) = (130u32, 360u32, 18u32, 24u32);
    let h = top + row_h * rows.len() as u32 + 22;
    let mut img = RgbImage::from_pixel(label_w + bar_w + 60, h, Rgb([255, 255, 255]));
    text(&mut img, 6, 6, title, Rgb([0, 0, 0]));
    let lo = rows.iter().map(|r| r.1).fold(f64::INFINITY, f64::min) - 1.0;
    let hi = rows.iter().map(|r| r.1).fold(f64::NEG_INFINITY, f64::max) + 1.0;
    let x_of = |v: f64| label_w as f64 + ((v - lo) / (hi - lo).max(1e-9)).clamp(0.0, 1.0) * bar_w as f64;
    text(&mut img, label_w, h - 13, &format!("{lo:.1}"), Rgb([150, 150, 150]));
    text(&mut img, label_w + bar_w - 24, h - 13, &format!("{hi:.1}"), Rgb([150, 150, 150]));
    for (i, (name, v)) in rows.iter().enumerate() {
        let y = top + row_h * i as u32;
        text(&mut img, 6, y + 5, &name.replace('_', " "), Rgb([0, 0, 0]));
        rect(&mut img, (label_w, y + 3), (x_of(*v) as u32 + 1, y + row_h - 3), Rgb([40, 110, 200]));
        text(&mut img, x_of(*v) as u32 + 4, y + 5, &format!("{v:.2}"), Rgb([0, 0, 0]));
    }
    img
}

/// Pairs the paper's claims are about, where both rows were run: which is higher, and whether
/// the intervals separate them.
fn comparisons(rows: &[Row], res: &[Result1]) -> String {
    let find = |n: &str| rows.iter().position(|r| r.name == n);
    let pairs = [
        ("scripted_10", "scripted_50", "more scripted demos"),
        ("scripted_10", "model_1x200", "1 source + 200 generated vs 10 scripted (paper: 13/20 vs 0/20)"),
        ("scripted_50", "model_5x200", "5 sources + 200 generated vs 50 scripted (paper: 17/20 vs 11/20)"),
        ("model_1x200", "model_5x200", "more sources under generation (paper: 13 → 17/20)"),
        ("scripted_10", "render_1x200", "1 source + 200 edited (true views) vs 10 scripted"),
        ("model_1x200", "render_1x200", "true views vs the video model's, same edits"),
        ("render_1x50", "render_1x400", "the generation-count curve's ends"),
    ];
    let mut out = String::new();
    for (a, b, what) in pairs {
        let (Some(i), Some(j)) = (find(a), find(b)) else { continue };
        let (x, y) = (&res[i], &res[j]);
        let verdict = if y.lo > x.hi {
            "higher, intervals separate"
        } else if y.hi < x.lo {
            "lower, intervals separate"
        } else if y.rate() > x.rate() {
            "higher, intervals overlap (not resolved)"
        } else if y.rate() < x.rate() {
            "lower, intervals overlap (not resolved)"
        } else {
            "equal"
        };
        out += &format!(
            "- {what}: `{b}` {}/{} against `{a}` {}/{} — {verdict}.\n",
            y.successes, y.layouts, x.successes, x.layouts
        );
    }
    out
}

/// Horizontal bars (success rate) with 95 % interval whiskers, one row per table row.
fn chart(rows: &[Row], res: &[Result1]) -> RgbImage {
    let (label_w, bar_w, row_h, top) = (230u32, 320u32, 18u32, 24u32);
    let h = top + row_h * rows.len() as u32 + 24;
    let mut img = RgbImage::from_pixel(label_w + bar_w + 20, h, Rgb([255, 255, 255]));
    let (black, grey) = (Rgb([0, 0, 0]), Rgb([150, 150, 150]));
    text(&mut img, 6, 6, "SUCCESS RATE, 95% INTERVAL", black);
    let x_of = |p: f64| label_w as f64 + p.clamp(0.0, 1.0) * bar_w as f64;
    for k in 0..=4 {
        let x = x_of(k as f64 / 4.0);
        line(&mut img, (x, top as f64 - 4.0), (x, (h - 20) as f64), Rgb([225, 225, 225]));
        text(&mut img, (x as u32).saturating_sub(9), h - 14, &format!("{}%", 25 * k), grey);
    }
    for (i, (r, x)) in rows.iter().zip(res).enumerate() {
        let y = top + row_h * i as u32;
        let colour = match r.kind {
            Kind::Scripted => Rgb([90, 90, 90]),
            Kind::Model => Rgb([220, 110, 30]),
            Kind::Render => Rgb([40, 110, 200]),
        };
        let label = r.short_label();
        text(&mut img, 6, y + 5, &label, black);
        rect(&mut img, (label_w, y + 3), (x_of(x.rate()) as u32 + 1, y + row_h - 3), colour);
        let ym = (y + row_h / 2) as f64;
        line(&mut img, (x_of(x.lo), ym), (x_of(x.hi), ym), black);
        for e in [x.lo, x.hi] {
            line(&mut img, (x_of(e), ym - 3.0), (x_of(e), ym + 3.0), black);
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eval(dir: &Path, row: &str, successes: usize, grasps: usize) {
        let p = dir.join("eval").join(row);
        std::fs::create_dir_all(&p).unwrap();
        let v = serde_json::json!({"successes": successes, "layouts": 50, "grasps": grasps, "wilson95": [0.01, 0.5]});
        std::fs::write(p.join("eval.json"), v.to_string()).unwrap();
    }

    #[test]
    fn merge_keeps_the_earlier_rows_and_replaces_this_runs() {
        let t = tempfile::tempdir().unwrap();
        let (dir, docs) = (t.path().join("cache"), t.path().join("docs"));
        let row = |n: &str| Row::parse(n).unwrap();
        eval(&dir, "scripted_10", 3, 5);
        eval(&dir, "render_1x50", 30, 34);
        let none = BTreeMap::new();
        write_policy_table(&[row("render_1x50"), row("scripted_10")], &dir, &docs, &none, false).unwrap();
        let first = std::fs::read_to_string(docs.join("policy.csv")).unwrap();
        // Remade in a later run with a new result, merged: the other row comes from the CSV.
        std::fs::remove_dir_all(dir.join("eval/scripted_10")).unwrap();
        eval(&dir, "render_1x50", 29, 33);
        eval(&dir, "model_1x200", 7, 12);
        write_policy_table(&[row("model_1x200"), row("render_1x50")], &dir, &docs, &none, true).unwrap();
        let csv = std::fs::read_to_string(docs.join("policy.csv")).unwrap();
        let names: Vec<&str> = csv.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
        assert_eq!(names, ["scripted_10", "model_1x200", "render_1x50"], "the study's row order");
        assert_eq!(csv.lines().nth(1), first.lines().nth(1), "the kept row, unchanged");
        assert!(csv.lines().nth(3).unwrap().starts_with("render_1x50,Render,1,50,0,29,50,"));
        let md = std::fs::read_to_string(docs.join("policy.md")).unwrap();
        assert!(md.contains("Merged (`--merge`): `scripted_10` kept"), "{md}");
        // Without --merge the table is this run's rows only.
        write_policy_table(&[row("model_1x200")], &dir, &docs, &none, false).unwrap();
        assert_eq!(std::fs::read_to_string(docs.join("policy.csv")).unwrap().lines().count(), 2);
    }

    #[test]
    fn a_bad_earlier_table_is_named_with_its_line_and_field() {
        let t = tempfile::tempdir().unwrap();
        let (dir, docs) = (t.path().join("cache"), t.path().join("docs"));
        eval(&dir, "scripted_10", 3, 5);
        std::fs::create_dir_all(&docs).unwrap();
        let good = "render_1x50,Render,1,50,0,30,50,0.6,0.46,0.72,34,–";
        for (body, want) in [
            (format!("{CSV_HEADER}\n{good}\nscripted_20,Scripted,20,0,0,x,50,0,0,0,7,9/20\n"), "line 3: `successes`"),
            (format!("{CSV_HEADER}\nscripted_20,Scripted,20\n"), "line 2: 3 fields"),
            (format!("{CSV_HEADER}\nscripted_20,Scripted,20,0,0,60,50,1,0,1,7,9/20\n"), "60 successes of 50"),
            (
                format!("{CSV_HEADER}\nscripted_20,Scripted,20,0,0,3,50,0,NaN,0.2,7,9/20\n"),
                "`wilson_lo`, `wilson_hi` = NaN",
            ),
            (format!("row,kind\n{good}\n"), "header"),
        ] {
            std::fs::write(docs.join("policy.csv"), body).unwrap();
            let rows = [Row::parse("scripted_10").unwrap()];
            let e = format!("{:#}", write_policy_table(&rows, &dir, &docs, &BTreeMap::new(), true).unwrap_err());
            assert!(e.contains("policy.csv") && e.contains(want), "{e}");
        }
        std::fs::remove_file(docs.join("policy.csv")).unwrap();
        let rows = [Row::parse("scripted_10").unwrap()];
        let e = format!("{:#}", write_policy_table(&rows, &dir, &docs, &BTreeMap::new(), true).unwrap_err());
        assert!(e.contains("policy.csv") && e.contains("--merge"), "{e}");
    }
}
