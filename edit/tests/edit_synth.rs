//! `infer edit` end to end on the synthetic world, scored against re-rendered ground truth:
//! outputs in the authors' format, resume, ablation directions, the identity edit, bad input.

use data::synth::{Flavor, ParamLayout, SynthConfig};
use edit::config::EditConfig;
use edit::pipeline::{Job, Summary, run};
use edit::robot::RobotModel;
use edit::source::{DepthSource, SourceDemo};
use std::path::Path;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn source(dir: &Path) -> SourceDemo {
    let cfg = SynthConfig {
        flavor: Flavor::Real,
        episodes: 1,
        frames: 120,
        seed: 5,
        width: 160,
        height: 120,
        task_id: 9001,
        with_cup: false,
        param_layout: ParamLayout::Beta,
        scene_seed: None,
    };
    let ids = data::synth::generate(dir, &cfg, &|_, _| {}).unwrap();
    SourceDemo::open(dir, "9001", &ids[0], &DepthSource::Truth, None).unwrap()
}

fn config(sets: &[&str]) -> EditConfig {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    data::config::load(&Path::new(ROOT).join("../configs/edit/synth_world.toml"), &sets).unwrap().parse().unwrap()
}

fn edit(src: &SourceDemo, cfg: &EditConfig, out: &Path, n: usize) -> Summary {
    edit_with(src, cfg, out, n, false)
}

fn edit_with(src: &SourceDemo, cfg: &EditConfig, out: &Path, n: usize, truth_views: bool) -> Summary {
    let robot = RobotModel::load(&cfg.robot, Path::new(".")).unwrap();
    run(&Job { cfg, src, robot: &robot, out, n_demos: n, eval_every: 6, keep: None, truth_views }, &|_| {}).unwrap()
}

fn region(s: &Summary, name: &str, field: &str) -> f64 {
    s.demos.iter().map(|d| d.eval.as_ref().unwrap()[name][field].as_f64().unwrap()).sum::<f64>() / s.demos.len() as f64
}

#[test]
fn edited_demos_match_the_re_rendered_truth_and_resume() {
    let tmp = tempfile::tempdir().unwrap();
    let src = source(&tmp.path().join("synth"));
    let out = tmp.path().join("edit");
    let cfg = config(&[]);
    let s = edit(&src, &cfg, &out, 2);
    assert_eq!(s.demos.len(), 2, "rejections {:?}, failures {:?}", s.rejections, s.failed_plans);
    assert_eq!(s.parsed.segments.len(), 4, "{:?}", s.parsed);
    assert_eq!(s.segmentation.objects.len(), 2);
    for d in &s.demos {
        let dir = &d.path;
        for f in [
            "head_frame.png",
            "hand_left_frame.png",
            "hand_right_frame.png",
            "head_extrinsic_params_aligned.json",
            "hand_left_extrinsic_params_aligned.json",
            "head_intrinsic_params.json",
            "aligned_joints.h5",
            "meta_info.json",
            "depthmap.npz",
            "depthmap_canny.npz",
            "first_frame.ply",
            "eval_preview.png",
            "depth_preview.mp4",
            "canny_preview.mp4",
        ] {
            assert!(dir.join(f).exists(), "{} missing", dir.join(f).display());
        }
        let meta: serde_json::Value = data::atomic::read_json(&dir.join("meta_info.json")).unwrap();
        let t = meta["n_frames"].as_u64().unwrap() as usize;
        assert_eq!(data::video::probe(&dir.join("depth_preview.mp4")).unwrap().frames, t);
        assert_eq!(t, d.frames);
        assert_eq!(meta["stage_starts"][0], serde_json::json!(["prepare", 0]));
        assert_eq!(meta["stage_starts"][1][1], 30, "30 prepare frames");
        let (descr, shape, bytes) = edit::npz::read(&dir.join("depthmap.npz")).unwrap();
        assert_eq!((descr.as_str(), shape.clone()), ("<u2", vec![t, 3, 120, 160]));
        let mm: Vec<u16> = bytes.chunks(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect();
        assert!(mm.iter().all(|&v| v > 0), "every pixel has depth");
        let (_, cs, canny) = edit::npz::read(&dir.join("depthmap_canny.npz")).unwrap();
        assert_eq!(cs, shape);
        let edges = canny.iter().filter(|&&v| v == 255).count() as f64 / canny.len() as f64;
        assert!(edges > 0.005 && edges < 0.3, "edge share {edges}");
        // The joints file reads back with the release reader; state/end is FK of the joints.
        let p = data::proprio::ProprioStats::read(&dir.join("aligned_joints.h5")).unwrap();
        assert_eq!(p.len(), t);
        let robot = RobotModel::load(&cfg.robot, Path::new(".")).unwrap();
        for k in [0, t / 2, t - 1] {
            let j: [f64; 14] = std::array::from_fn(|i| p.joint_position.row(k)[i]);
            let q = robot.values(&j, src.head, src.waist, [0.0; 2]);
            let e = robot.ee_pose(&q, 1).translation.vector;
            let rec = &p.end_position.row(k)[3..6];
            assert!((0..3).all(|i| (e[i] - rec[i]).abs() < 1e-9));
        }
        assert_eq!(
            data::camera::read_extrinsics_aligned(&dir.join("hand_right_extrinsic_params_aligned.json")).unwrap().len(),
            t
        );
        // Joint limits hold on every frame.
        for k in 0..t {
            for (a, arm) in robot.arms.iter().enumerate() {
                for (i, name) in arm.joints.iter().enumerate() {
                    let j = robot.robot.joint(name).unwrap();
                    let v = p.joint_position.row(k)[7 * a + i];
                    assert!(v >= j.lower - 1e-9 && v <= j.upper + 1e-9, "frame {k} {name} = {v}");
                }
            }
        }
        // Kinematics: the planned end-effector poses are reached.
        assert!(meta["plan"]["ee_pos_mm_max"].as_f64().unwrap() < 5.0, "{}", meta["plan"]);
    }
    assert!(!out.join(".staging").exists(), "no staging folder (nor half demo) left behind");
    // Against the truth: the re-rendered arm is exact, the rest within centimetres, few ghosts.
    assert!(region(&s, "arm", "mae_m") < 2e-3, "{:?}", s.demos[0].eval);
    assert!(region(&s, "rest", "mae_m") < 0.02, "{:?}", s.demos[0].eval);
    assert!(region(&s, "uncovered", "ghost_2cm") < 0.05, "{:?}", s.demos[0].eval);
    assert!(region(&s, "objects", "bad_2cm") < 0.4, "{:?}", s.demos[0].eval);
    // Resume: complete demos are kept as they are; a half demo is rebuilt.
    let mtime = |p: &Path| std::fs::metadata(p).unwrap().modified().unwrap();
    let before = mtime(&s.demos[0].path.join("depthmap.npz"));
    std::fs::remove_dir_all(&s.demos[1].path).unwrap();
    std::fs::create_dir_all(out.join(".staging").join(&s.demos[1].name)).unwrap();
    std::fs::write(out.join(".staging").join(&s.demos[1].name).join("depthmap.npz"), b"half").unwrap();
    let again = edit(&src, &cfg, &out, 2);
    assert!(again.demos[0].resumed && !again.demos[1].resumed);
    assert_eq!(mtime(&again.demos[0].path.join("depthmap.npz")), before);
    let (_, shape, _) = edit::npz::read(&again.demos[1].path.join("depthmap.npz")).unwrap();
    assert_eq!(shape[0], again.demos[1].frames);
    assert!(!out.join(".staging").exists(), "the half demo's staging folder is gone after the resume");

    // Ablations move the numbers the way the paper says (same seed, same candidates).
    let off = edit(
        &src,
        &config(&["options.previews=false", "options.pose_correction=false"]),
        &tmp.path().join("no_pose"),
        2,
    );
    assert!(
        region(&off, "arm", "mae_m") > 5.0 * region(&s, "arm", "mae_m").max(1e-3),
        "arm {} vs {}",
        region(&off, "arm", "mae_m"),
        region(&s, "arm", "mae_m")
    );
    assert!(region(&off, "uncovered", "ghost_2cm") > region(&s, "uncovered", "ghost_2cm"));
    let nobg =
        edit(&src, &config(&["options.previews=false", "options.background=\"none\""]), &tmp.path().join("no_bg"), 2);
    assert!(
        region(&nobg, "uncovered", "mae_m") > region(&s, "uncovered", "mae_m"),
        "uncovered {} vs {}",
        region(&nobg, "uncovered", "mae_m"),
        region(&s, "uncovered", "mae_m")
    );
    let jump = edit(
        &src,
        &config(&["options.previews=false", "options.smooth_relocation=false"]),
        &tmp.path().join("no_smooth"),
        2,
    );
    let j = |s: &Summary| s.demos.iter().map(|d| d.step_jump.unwrap()[0]).sum::<f64>();
    assert!(j(&jump) > 3.0 * j(&s), "first-frame change {} vs {}", j(&jump), j(&s));
}

#[test]
fn an_identity_edit_reproduces_the_source() {
    let tmp = tempfile::tempdir().unwrap();
    let src = source(&tmp.path().join("synth"));
    let cfg = config(&[
        "options.previews=false",
        "generation.trans_range.object=[[0.0,0.0,0.0],[0.0,0.0,0.0]]",
        "generation.trans_range.target=[[0.0,0.0,0.0],[0.0,0.0,0.0]]",
        "generation.rot_range.object=[0.0,0.0]",
        "generation.rot_range.target=[0.0,0.0]",
        "options.smooth_relocation=false",
    ]);
    let s = edit_with(&src, &cfg, &tmp.path().join("edit"), 1, true);
    let d = &s.demos[0];
    let meta: serde_json::Value = data::atomic::read_json(&d.path.join("meta_info.json")).unwrap();
    let frames: Vec<usize> =
        meta["source_frames"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    assert_eq!(frames.len(), src.n, "identity keeps the source's timing");
    let (_, _, bytes) = edit::npz::read(&d.path.join("depthmap.npz")).unwrap();
    let px = src.width * src.height;
    let (mut bad, mut n) = (0usize, 0usize);
    for (k, &f) in frames.iter().enumerate() {
        assert_eq!(f, k);
        for v in 0..3 {
            for i in 0..px {
                let truth = src.depth[f][v][i];
                if truth <= 0.0 {
                    continue;
                }
                let o = 2 * ((k * 3 + v) * px + i);
                let got = u16::from_le_bytes([bytes[o], bytes[o + 1]]) as f32 / 1000.0;
                n += 1;
                if (got - truth).abs() > 0.02 {
                    bad += 1;
                }
            }
        }
    }
    assert!((bad as f64) < 0.03 * n as f64, "{bad} of {n} pixels off by > 2 cm");
    // The true views of the identity edit's state are the source's own frames (up to the
    // source videos' encoding): every 30th frame of every view.
    let (descr, shape, rgb) = edit::npz::read(&d.path.join(edit::output::TRUTH_VIEWS)).unwrap();
    assert_eq!((descr.as_str(), shape.as_slice()), ("|u1", [src.n, 3, src.height, src.width, 3].as_slice()));
    let ep = src.name.split_once('_').unwrap().1;
    let videos = tmp.path().join("synth/observations/9001").join(ep).join("videos");
    let picks: Vec<usize> = (0..src.n).step_by(30).collect();
    for (v, cam) in ["head", "hand_left", "hand_right"].iter().enumerate() {
        let got = data::video::read_frames(&videos.join(format!("{cam}_color.mp4")), &picks).unwrap();
        for (f, frame) in picks.iter().zip(&got) {
            let o = (f * 3 + v) * px * 3;
            let mae =
                rgb[o..o + px * 3].iter().zip(&frame.data).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>()
                    / (px * 3) as f64;
            assert!(mae < 6.0, "{cam} frame {f}: true view {mae:.2}/255 from the source video");
        }
    }
}

#[test]
fn bad_input_names_the_file_or_key() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("synth");
    let src = source(&root);
    let ep = src.name.split_once('_').unwrap().1.to_string();
    // A missing depth frame.
    let gt = root.join("ground_truth/9001").join(&ep);
    std::fs::remove_file(gt.join("depth/hand_left/000007.png")).unwrap();
    let e = SourceDemo::open(&root, "9001", &ep, &DepthSource::Truth, None).err().unwrap().to_string();
    assert!(e.contains("hand_left/000007.png"), "{e}");
    // A typo in the config.
    let cfg_path = tmp.path().join("typo.toml");
    std::fs::write(
        &cfg_path,
        format!(
            "extends = \"{}\"\n[options]\npose_corection = false\n",
            Path::new(ROOT).join("../configs/edit/synth_world.toml").display()
        ),
    )
    .unwrap();
    let e = data::config::load(&cfg_path, &[]).and_then(|l| l.parse::<EditConfig>()).err().unwrap().to_string();
    assert!(e.contains("pose_corection"), "{e}");
    // Masks from files: a wrong-sized mask is refused naming the file.
    let masks = tmp.path().join("masks");
    std::fs::create_dir_all(&masks).unwrap();
    image::GrayImage::new(10, 10).save(masks.join("head_mug.png")).unwrap();
    let src = SourceDemo::open(&root, "9001", &ep, &DepthSource::Noisy { seed: 1 }, Some(70)).ok();
    assert!(src.is_none(), "the missing frame is still missing");
    std::fs::copy(gt.join("depth/hand_left/000006.png"), gt.join("depth/hand_left/000007.png")).unwrap();
    let src = SourceDemo::open(&root, "9001", &ep, &DepthSource::Truth, None).unwrap();
    let mut cfg = config(&["options.segmenter=\"files\""]);
    cfg.options.mask_dir = Some(masks.clone());
    let robot = RobotModel::load(&cfg.robot, Path::new(".")).unwrap();
    let e = run(
        &Job {
            cfg: &cfg,
            src: &src,
            robot: &robot,
            out: &tmp.path().join("e"),
            n_demos: 1,
            eval_every: 0,
            keep: None,
            truth_views: false,
        },
        &|_| {},
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("head_mug.png") && e.contains("10×10"), "{e}");
}

#[test]
fn texture_hook_replaces_only_the_table_in_the_first_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let src = source(&tmp.path().join("synth"));
    let cfg = config(&[]);
    let robot = RobotModel::load(&cfg.robot, Path::new(".")).unwrap();
    let parsed = edit::segments::parse_auto(&src.gripper, &cfg.moving_arms(), 30, 40, 40).unwrap();
    let seg = edit::segment::segment(&src, &robot, &cfg, &parsed).unwrap();
    let tex = image::RgbImage::from_pixel(8, 8, image::Rgb([255, 0, 255]));
    let (frames, n) = edit::texture::retexture(&src, &robot, &seg, &tex, 0.25);
    assert!(n > 1000, "{n} pixels");
    // Truth: changed pixels are table pixels (instance 1) of frame 0.
    let (_, _, inst) =
        data::synth::truth::read_instance_png(&src.truth_dir.as_ref().unwrap().join("instance/head/000000.png"))
            .unwrap();
    let (mut changed, mut on_table) = (0, 0);
    for i in 0..src.width * src.height {
        if frames[0].data[3 * i..3 * i + 3] != src.first_rgb[0].data[3 * i..3 * i + 3] {
            changed += 1;
            if inst[i] == data::synth::scene::ID_TABLE {
                on_table += 1;
            }
        }
    }
    assert!(
        changed > 500 && on_table as f64 > 0.97 * changed as f64,
        "{on_table} of {changed} changed pixels are table"
    );
}

#[test]
fn dual_arm_segments_and_unreachable_layouts() {
    let tmp = tempfile::tempdir().unwrap();
    let src = source(&tmp.path().join("synth"));
    // Both arms listed: the right one works on the mug, then the left one moves while the right
    // (engaged) follows the mug rigidly with per-frame IK.
    let cfg = config(&[
        "fixed_arms=[]",
        "options.segmenter=\"truth\"",
        "parsing_frames={prepare=10, \"right-motion-1\"=0, \"right-skill-1\"=40, \"left-motion-1\"=90, end=119}",
    ]);
    let robot = RobotModel::load(&cfg.robot, Path::new(".")).unwrap();
    let parsed = edit::segments::parse_manual(cfg.parsing_frames.as_ref().unwrap(), &cfg.moving_arms(), src.n).unwrap();
    let seg = edit::segment::segment(&src, &robot, &cfg, &parsed).unwrap();
    let planner = edit::plan::Planner::new(&robot, &src, &seg, &parsed, &cfg);
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let (l, plan) = edit::layout::candidates(&cfg, 2, 0, &mut rng)
        .into_iter()
        .filter(|l| edit::layout::geometric_reject(&cfg, &seg, l).is_none() && planner.reachable(l, 1))
        .find_map(|l| planner.plan(&l, 1).ok().map(|p| (l, p)))
        .expect("a plannable layout among the candidates");
    let following: Vec<&edit::plan::OutFrame> = plan.frames.iter().filter(|f| f.stage == "left-motion-1").collect();
    assert!(!following.is_empty());
    let mug = l.transform(&seg.objects, 0, 1.0);
    for f in following {
        let target = f.ee_target[1].expect("the engaged right arm has an IK target");
        let want = mug * planner.source_ee(f.src, 1);
        assert!((target.translation.vector - want.translation.vector).norm() < 1e-9);
        let q = robot.values(&f.joints, src.head, src.waist, src.gripper[f.src]);
        assert!((robot.ee_pose(&q, 1).translation.vector - want.translation.vector).norm() < 5e-3);
    }
    assert!(plan.stats.ee_pos_mm_max < 5.0, "{:?}", plan.stats);
    // Layouts far out of reach: every candidate is rejected and counted; nothing is written.
    let far = config(&[
        "generation.trans_range.object=[[0.6,0.6,0.0],[0.7,0.7,0.0]]",
        "generation.trans_range.target=[[-0.7,-0.7,0.0],[-0.6,-0.6,0.0]]",
        "generation.check_multiply=2",
        "options.previews=false",
    ]);
    let out = tmp.path().join("far");
    let s = edit(&src, &far, &out, 2);
    assert!(s.demos.is_empty());
    assert_eq!(s.rejections.checked, 8);
    assert_eq!(
        s.rejections.ik + s.rejections.overlap + s.rejections.order + s.failed_plans.len(),
        8,
        "{:?}",
        s.rejections
    );
    let written = std::fs::read_dir(&out)
        .map(|r| r.filter_map(|e| e.ok()).filter(|e| e.file_name().to_string_lossy().contains("_trans_")).count())
        .unwrap_or(0);
    assert_eq!(written, 0);
}
