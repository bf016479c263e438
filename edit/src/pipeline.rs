//! `infer edit`: one source demo → N edited demos. Segmentation, segment parsing, background,
//! then candidates are checked and planned one by one until N demos exist; each demo's frames are
//! composed in parallel chunks and streamed to its writer. Demos already complete in the output
//! folder are kept (resume); a candidate whose plan fails is counted and skipped.

use crate::background::{self, Background};
use crate::compose::{Composed, Composer};
use crate::conditions::depth_canny_edit;
use crate::config::{Background as BgMode, EditConfig};
use crate::eval::{Report, Truth};
use crate::layout::{self, Layout, Rejections};
use crate::output::DemoWriter;
use crate::plan::{Plan, Planner};
use crate::robot::RobotModel;
use crate::segment::{self, SceneSeg};
use crate::segments::{self, Parsed};
use crate::source::SourceDemo;
use crate::{EditError, Result};
use rand::SeedableRng;
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub enum Event<'a> {
    Stage(&'a str),
    Demo { index: usize, total: usize, frames: usize },
    Frames { done: usize, total: usize },
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Timings {
    pub segment_s: f64,
    pub background_s: f64,
    pub sample_s: f64,
    pub plan_s: f64,
    pub compose_s: f64,
    pub canny_s: f64,
    /// Writing, on the main thread while the next chunk is composed (overlaps `compose_s`).
    pub write_s: f64,
    pub eval_s: f64,
    /// Wall time of the demos' frame loops (composition, Canny and writing together).
    pub frames_s: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct DemoSummary {
    pub name: String,
    pub path: PathBuf,
    pub frames: usize,
    pub resumed: bool,
    pub eval: Option<serde_json::Value>,
    #[serde(skip)]
    pub report: Option<Report>,
    pub step_jump: Option<[f64; 2]>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub demos: Vec<DemoSummary>,
    /// Demos accepted, this process's and (with `Job::keep`) the other shards'.
    pub accepted: usize,
    pub rejections: Rejections,
    pub failed_plans: Vec<String>,
    pub timings: Timings,
    pub parsed: Parsed,
    pub segmentation: SceneSeg,
}

pub struct Job<'a> {
    pub cfg: &'a EditConfig,
    pub src: &'a SourceDemo,
    pub robot: &'a RobotModel,
    pub out: &'a Path,
    pub n_demos: usize,
    /// Score every k-th frame against the synthetic ground truth (0: no evaluation).
    pub eval_every: usize,
    /// Which demo indices this process writes (`infer run --shard`); the others are still
    /// sampled and planned, so that demo k is the same candidate in every shard.
    pub keep: Option<&'a (dyn Fn(usize) -> bool + Sync)>,
    /// Also render every output frame's edited state from the synthetic ground truth
    /// (`rgb_truth.npz`): the views `infer run` uses with `videogen.mode = "render"`.
    pub truth_views: bool,
}

fn secs(t: Instant) -> f64 {
    t.elapsed().as_secs_f64()
}

/// Frames composed per parallel chunk.
pub const CHUNK: usize = 32;

pub fn run(job: &Job, on: &(dyn Fn(Event) + Sync)) -> Result<Summary> {
    run_streaming(job, on, &mut |_| Ok(()))
}

/// `run`, handing each demo to `done` as soon as it is complete (or found complete), before the
/// next is composed: `infer run` generates its videos there.
pub fn run_streaming(
    job: &Job,
    on: &(dyn Fn(Event) + Sync),
    done: &mut dyn FnMut(&DemoSummary) -> Result<()>,
) -> Result<Summary> {
    let (cfg, src, robot) = (job.cfg, job.src, job.robot);
    cfg.validate().map_err(EditError::Config)?;
    let mut tm = Timings::default();
    on(Event::Stage("segmenting"));
    let t = Instant::now();
    let moving = cfg.moving_arms();
    let parsed = match &cfg.parsing_frames {
        Some(f) => segments::parse_manual(f, &moving, src.n)?,
        None if cfg.options.parsing == crate::config::Parsing::TaskInfo => {
            segments::parse_task_info(&src.task_segments, &src.gripper, &moving, 30, cfg.options.auto_pre)?
        }
        None => segments::parse_auto(&src.gripper, &moving, 30, cfg.options.auto_pre, cfg.options.auto_post)?,
    };
    let seg = segment::segment(src, robot, cfg, &parsed)?;
    let planner = Planner::new(robot, src, &seg, &parsed, cfg);
    tm.segment_s = secs(t);
    on(Event::Stage("background"));
    let t = Instant::now();
    let bg: Option<Background> = match cfg.options.background {
        BgMode::Complete => Some(background::build(src, robot, &seg, &planner, cfg.options.background_stride)),
        BgMode::External => {
            let dir = cfg.options.background_dir.as_ref().ok_or_else(|| {
                EditError::Config("options.background = \"external\" needs options.background_dir".into())
            })?;
            let (b, scales) = background::external(src, &seg, dir)?;
            tracing::info!("external background {} aligned to frame 0 by plane scales {scales:.4?}", dir.display());
            Some(b)
        }
        BgMode::None => None,
    };
    tm.background_s = secs(t);
    let truth = if job.eval_every > 0 || job.truth_views { Some(Truth::load(src, robot)?) } else { None };
    let object_map: Vec<usize> = match &truth {
        Some(t) => seg
            .objects
            .iter()
            .map(|o| {
                t.object_index(&o.name)
                    .ok_or_else(|| EditError::Config(format!("the synthetic scene has no object `{}`", o.name)))
            })
            .collect::<Result<_>>()?,
        None => vec![],
    };
    let composer = Composer::new(src, robot, &seg, &planner, bg.as_ref(), cfg);
    let first_rgb = match &cfg.options.texture {
        Some(p) => {
            let tex = image::open(p).map_err(|e| EditError::Input(p.clone(), format!("texture: {e}")))?.to_rgb8();
            let (f, n) = crate::texture::retexture(src, robot, &seg, &tex, cfg.options.texture_tile);
            tracing::info!("table retextured with {} in {n} first-frame pixels", p.display());
            f
        }
        None => src.first_rgb.clone(),
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.generation.seed);
    let cands = layout::candidates(cfg, seg.objects.len(), job.n_demos, &mut rng);
    let mut rej = Rejections::default();
    let mut failed = vec![];
    let mut demos = vec![];
    // Demos accepted so far, this process's and (with `keep`) the other shards'.
    let mut made = 0usize;
    let keep = |i: usize| job.keep.is_none_or(|f| f(i));
    for (k, l) in cands.into_iter().enumerate() {
        if made >= job.n_demos {
            break;
        }
        let idx = made;
        let name = format!("{}_trans_{idx:04}", src.name);
        let dest = job.out.join(&name);
        if dest.exists() {
            let meta: serde_json::Value = data::atomic::read_json(&dest.join("meta_info.json"))?;
            match meta["candidate"].as_u64() {
                Some(c) if c == k as u64 => {
                    made += 1;
                    demos.push(DemoSummary {
                        name,
                        path: dest,
                        frames: meta["n_frames"].as_u64().unwrap_or(0) as usize,
                        resumed: true,
                        eval: meta.get("eval").cloned(),
                        report: None,
                        step_jump: None,
                    });
                    done(demos.last().expect("just pushed"))?;
                    continue;
                }
                // Candidates before the kept one were rejected by the earlier (identical) run.
                Some(c) if c > k as u64 => continue,
                _ => {}
            }
            return Err(EditError::Input(
                dest,
                format!(
                    "holds candidate {} of another run, this run's demo {idx} is candidate {k} (config or \
                     source changed?); remove it or use another --out",
                    meta["candidate"]
                ),
            ));
        }
        let t = Instant::now();
        rej.checked += 1;
        match layout::geometric_reject(cfg, &seg, &l) {
            Some("overlap") => {
                rej.overlap += 1;
                continue;
            }
            Some(_) => {
                rej.order += 1;
                continue;
            }
            None => {}
        }
        if !planner.reachable(&l, k as u64) {
            rej.ik += 1;
            tm.sample_s += secs(t);
            continue;
        }
        tm.sample_s += secs(t);
        let t = Instant::now();
        let plan = match planner.plan(&l, k as u64) {
            Ok(p) => p,
            Err(why) => {
                failed.push(format!("candidate {k}: {why}"));
                tm.plan_s += secs(t);
                continue;
            }
        };
        tm.plan_s += secs(t);
        made += 1;
        if !keep(idx) {
            continue;
        }
        on(Event::Demo { index: idx, total: job.n_demos, frames: plan.frames.len() });
        let d = write_demo(
            job,
            &composer,
            &plan,
            &l,
            k,
            &name,
            &seg,
            truth.as_ref(),
            &object_map,
            &first_rgb,
            &mut tm,
            on,
        )?;
        demos.push(d);
        done(demos.last().expect("just pushed"))?;
    }
    if made < job.n_demos {
        tracing::warn!(
            "{} of {} demos: candidates exhausted ({} checked, {} out of IK reach, {} overlapping, {} in the \
             wrong order, {} plans failed)",
            made,
            job.n_demos,
            rej.checked,
            rej.ik,
            rej.overlap,
            rej.order,
            failed.len()
        );
    }
    Ok(Summary { demos, accepted: made, rejections: rej, failed_plans: failed, timings: tm, parsed, segmentation: seg })
}

fn write_demo(
    job: &Job,
    composer: &Composer,
    plan: &Plan,
    l: &Layout,
    k: usize,
    name: &str,
    seg: &SceneSeg,
    truth: Option<&Truth>,
    object_map: &[usize],
    first_rgb: &[data::video::RgbFrame; 3],
    tm: &mut Timings,
    on: &(dyn Fn(Event) + Sync),
) -> Result<DemoSummary> {
    let (cfg, src) = (job.cfg, job.src);
    let (w, h) = (src.width, src.height);
    let n = plan.frames.len();
    let t_loop = Instant::now();
    let mut writer = DemoWriter::create(job.out, name, n, (w, h), &cfg.options, job.truth_views)?;
    let mut first: Option<Composed> = None;
    let mut report = truth.map(|_| Report::default());
    let mut prev_head: Option<Vec<f32>> = None;
    let mut max_step = 0f64;
    let mut first_jump = 0f64;
    let mut sheet: Vec<(usize, [Vec<f32>; 3], [Vec<f32>; 3])> = vec![];
    type Views = Option<[data::video::RgbFrame; 3]>;
    type Done = (Composed, [Vec<u8>; 3], [f64; 3], Option<(Report, [Vec<f32>; 3])>, Views);
    let compose = |c0: usize| -> (Vec<Done>, f64) {
        let t = Instant::now();
        let c1 = (c0 + CHUNK).min(n);
        let out = (c0..c1)
            .into_par_iter()
            .map(|i| {
                let t0 = Instant::now();
                let c = composer.frame(&plan.frames[i]);
                let tc = t0.elapsed().as_secs_f64();
                let t1 = Instant::now();
                let e: [Vec<u8>; 3] =
                    std::array::from_fn(|v| depth_canny_edit(&c.depth[v], w, h, cfg.generation.canny_thres2 as f32));
                let te = t1.elapsed().as_secs_f64();
                let t2 = Instant::now();
                let r = match truth {
                    Some(tr) if job.eval_every > 0 && i % job.eval_every == 0 => {
                        Some(tr.score(src, job.robot, &plan.frames[i], &c, object_map))
                    }
                    _ => None,
                };
                let views = match truth {
                    Some(tr) if job.truth_views => {
                        Some(tr.render_edited(src, job.robot, &plan.frames[i], &c.c2w, object_map).map(|r| r.rgb))
                    }
                    _ => None,
                };
                (c, e, [tc, te, t2.elapsed().as_secs_f64()], r, views)
            })
            .collect();
        (out, secs(t))
    };
    // Chunk k is written, then chunk k + 1 composed.
    let mut pending: Option<(usize, Vec<Done>)> = None;
    let mut next = 0;
    loop {
        let write = |pending: Option<(usize, Vec<Done>)>,
                     writer: &mut DemoWriter|
         -> Result<(Option<(usize, Vec<Done>)>, f64)> {
            let t = Instant::now();
            if let Some((_, out)) = &pending {
                for (c, e, _, _, views) in out {
                    writer.push(c, e)?;
                    if let Some(v) = views {
                        writer.push_truth(v)?;
                    }
                }
            }
            Ok((pending, secs(t)))
        };
        let (written, composed) = if next < n {
            // Chunk k + 1 composed (by the pool, from a thread of its own) while chunk k is
            // written here: the writer is one thread, the pool would otherwise idle a core.
            let compose = &compose;
            let (a, b) = std::thread::scope(|sc| {
                let h = sc.spawn(move || compose(next));
                let a = write(pending.take(), &mut writer);
                (a, h.join().expect("the composing thread panicked"))
            });
            (a?, Some(b))
        } else {
            (write(pending.take(), &mut writer)?, None)
        };
        tm.write_s += written.1;
        if let Some((c0, out)) = written.0 {
            for (i, (c, _, _, r, _)) in out.into_iter().enumerate() {
                if let (Some(rep), Some((r, gt))) = (report.as_mut(), r) {
                    rep.merge(&r);
                    let fi = c0 + i;
                    if sheet.len() < 4 && (sheet.is_empty() || fi >= sheet.len() * n / 4) {
                        sheet.push((fi, c.depth.clone(), gt));
                    }
                }
                if let Some(p) = &prev_head {
                    let m = p.iter().zip(&c.depth[0]).map(|(a, b)| (a - b).abs() as f64).sum::<f64>() / p.len() as f64;
                    max_step = max_step.max(m);
                } else {
                    first_jump = src.depth[0][0]
                        .iter()
                        .zip(&c.depth[0])
                        .filter(|(a, _)| **a > 0.0)
                        .map(|(a, b)| (a - b).abs() as f64)
                        .sum::<f64>()
                        / (w * h) as f64;
                }
                prev_head = Some(c.depth[0].clone());
                if c0 + i == 0 {
                    first = Some(c);
                }
            }
            on(Event::Frames { done: (c0 + CHUNK).min(n), total: n });
        }
        let Some((out, wall)) = composed else { break };
        // Split the chunk's wall time between composition, Canny and scoring by their CPU time.
        let cpu: [f64; 3] = out.iter().fold([0.0; 3], |a, o| [a[0] + o.2[0], a[1] + o.2[1], a[2] + o.2[2]]);
        let total = (cpu[0] + cpu[1] + cpu[2]).max(1e-9);
        tm.compose_s += wall * cpu[0] / total;
        tm.canny_s += wall * cpu[1] / total;
        tm.eval_s += wall * cpu[2] / total;
        pending = Some((next, out));
        next += CHUNK;
    }
    let eval = report.as_ref().map(|r| r.summary());
    let meta = serde_json::json!({
        "source": src.name,
        "candidate": k,
        "n_frames": n,
        "tool_offset_m": data::vgep::tool_offset(src.truth_dir.as_deref()),
        "stage_starts": plan.stage_starts,
        "source_frames": plan.frames.iter().map(|f| f.src).collect::<Vec<_>>(),
        "objects": seg.objects.iter().enumerate().map(|(i, o)| serde_json::json!({"name": o.name, "center": o.centre().as_slice(), "box_min": o.min, "box_max": o.max, "translation": l.trans[i], "rotation_deg": l.yaw_deg[i]})).collect::<Vec<_>>(),
        "plan": plan.stats,
        "first_frame_head_change_m": first_jump,
        "max_head_step_m": max_step,
        "eval": eval,
        "options": {"pose_correction": cfg.options.pose_correction, "arm_overwrite": cfg.options.arm_overwrite, "smooth_relocation": cfg.options.smooth_relocation, "background": cfg.options.background, "fill": cfg.options.fill},
    });
    if !sheet.is_empty() {
        crate::eval::preview(&writer.stage().join("eval_preview.png"), &sheet, w, h)?;
    }
    let t = Instant::now();
    let path = writer.finish(src, job.robot, plan, meta, first.as_ref(), first_rgb)?;
    tm.write_s += secs(t);
    tm.frames_s += secs(t_loop);
    Ok(DemoSummary {
        name: name.into(),
        path,
        frames: n,
        resumed: false,
        eval,
        report,
        step_jump: Some([first_jump, max_step]),
    })
}
