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
