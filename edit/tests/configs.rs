//! Every shipped editing config parses, validates and carries the released task parameters.

use edit::config::{EditConfig, Side};
use std::path::Path;

fn load(name: &str) -> EditConfig {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/edit").join(name);
    let c: EditConfig = data::config::load(&p, &[])
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .parse()
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    c.validate().unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    c
}

#[test]
fn shipped_edit_configs_parse_with_the_released_values() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/edit");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        if name.ends_with(".toml") {
            load(&name);
            n += 1;
        }
    }
    assert!(n >= 5, "{n} configs");
    let m = load("mug_to_basket.toml");
    assert_eq!((m.task_n_object, m.target_to_object, m.fixed_arms.clone()), (2, Some(Side::Left), vec![Side::Left]));
    assert_eq!(m.parsing_frames.as_ref().unwrap()["skill-2"], 270);
    assert_eq!(m.generation.rot_range.of(0), [-45.0, 15.0]);
    assert_eq!(m.generation.check_multiply, 10);
    let p = load("pour_water.toml");
    assert_eq!((p.desktop_z_thres, p.generation.trans_range.of(1)), (0.04, [[-0.1, -0.2, 0.0], [0.3, 0.2, 0.0]]));
    let l = load("lift_box.toml");
    assert_eq!((l.task_n_object, l.moving_arms(), l.generation.check_multiply), (1, vec![0, 1], 40));
    let s = load("scan_barcode.toml");
    assert_eq!((s.parsing_frames.as_ref().unwrap()["right-motion-2"], s.desktop_z_thres), (520, 0.01));
    let segs = edit::segments::parse_manual(s.parsing_frames.as_ref().unwrap(), &s.moving_arms(), 710).unwrap();
    assert_eq!(segs.segments.len(), 7);
}

/// Every `infer run` config loads (`extends` base.toml), its editing config exists and parses,
/// the four released tasks carry the authors' generation defaults, and the embedded default
/// names the shipped model.
#[test]
fn shipped_infer_configs_extend_the_base_with_the_authors_defaults() {
    use edit::dataset::{DepthMode, Format, RunConfig};
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/infer");
    let load = |name: &str| {
        let p = dir.join(name);
        let (c, l) = RunConfig::load(&p, &[]).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(l.files.iter().any(|f| f.ends_with("base.toml")), "{name} extends base.toml");
        let e = Path::new(&c.edit.config);
        let ec: EditConfig = data::config::load(e, &[]).unwrap().parse().unwrap();
        ec.validate().unwrap();
        c
    };
    for task in ["mug_to_basket", "pour_water", "lift_box", "scan_barcode"] {
        let c = load(&format!("{task}.toml"));
        let v = &c.videogen;
        assert_eq!((v.size, v.chunk, v.memory_frames, v.steps), ([384, 512], 25, 4, 6), "{task}");
        assert_eq!((c.edit.demos_per_source, c.depth.mode), (60, DepthMode::SensorRecon), "{task}");
        assert!(c.edit.config.ends_with(&format!("edit/{task}.toml")), "{task}: {}", c.edit.config);
        assert!(c.output.formats.contains(&Format::LerobotV3) && c.output.formats.contains(&Format::LerobotV21));
    }
    let s = load("synth_world.toml");
    assert!(s.source.root.is_empty() && s.depth.mode == DepthMode::Noisy);
    let run = Path::new(&s.videogen.run);
    assert!(run.join("model.bpk").is_file() && run.join("config.resolved.toml").is_file(), "{}", run.display());
    // A task config without its Metric-VGGT weights is refused by name.
    let e = RunConfig::load(&dir.join("lift_box.toml"), &["depth.weights=\"\"".into()]).err().unwrap().to_string();
    assert!(e.contains("depth.weights"), "{e}");
}
