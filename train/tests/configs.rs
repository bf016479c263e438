//! Every shipped experiment config resolves (its `extends` chain) and fits its schema, and the
//! ablations differ from their base only in what they say.

use std::path::{Path, PathBuf};

fn tomls(dir: &str) -> Vec<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs").join(dir);
    let mut v: Vec<PathBuf> = std::fs::read_dir(&d)
        .unwrap_or_else(|e| panic!("{}: {e}", d.display()))
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    v.sort();
    assert!(!v.is_empty(), "no configs in {}", d.display());
    v
}

#[test]
fn every_shipped_config_parses() {
    for p in tomls("recon") {
        let l = data::config::load(&p, &[]).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let _: train::recon::config::ReconConfig = l.parse().unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
    for p in tomls("videogen") {
        let l = data::config::load(&p, &[]).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let _: train::videogen::config::VideogenConfig = l.parse().unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
}

#[test]
fn ablations_change_only_what_they_name() {
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/recon");
    let get = |n: &str| -> train::recon::config::ReconConfig {
        data::config::load(&base.join(n), &[]).unwrap().parse().unwrap()
    };
    let (paper, released) = (get("metric_vggt.toml"), get("released.toml"));
    assert_eq!((paper.optim.lr_heads, paper.optim.lr_backbone), (2e-4, 2e-5), "the paper's LRs");
    assert_eq!((released.optim.lr_heads, released.optim.lr_backbone), (2e-5, 2e-5), "the released LRs");
    assert_eq!(
        (paper.data.samples_per_batch, paper.run.accum_steps, paper.run.steps * paper.run.accum_steps),
        (16, 4, 150_000)
    );
    assert_eq!(get("sim_only.toml").data.real_ratio, 0.0);
    assert_eq!(get("real_only.toml").data.real_ratio, 1.0);
    assert_eq!(get("no_camera_loss.toml").loss.camera, 0.0);
    let v = get("vggt_normalised.toml");
    assert_eq!(
        (v.loss.kind, v.loss.camera, v.loss.vggt_scale_by_points),
        (train::recon::loss::LossKind::Vggt, 5.0, true)
    );
    assert_eq!(v.optim.lr_heads, paper.optim.lr_heads, "everything else is inherited");
}

#[test]
fn videogen_ablations_change_only_what_they_name() {
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/videogen");
    let get = |n: &str| -> serde_json::Value {
        let c: train::videogen::config::VideogenConfig =
            data::config::load(&base.join(n), &[]).unwrap().parse().unwrap();
        serde_json::to_value(c).unwrap()
    };
    fn diff(a: &serde_json::Value, b: &serde_json::Value, at: &str, out: &mut Vec<String>) {
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                for (k, v) in x {
                    diff(v, &y[k], &format!("{at}{k}."), out);
                }
            }
            _ if a != b => out.push(at.trim_end_matches('.').to_string()),
            _ => {}
        }
    }
    let paper = get("r2e2r.toml");
    for (file, changed) in [
        ("no_depth.toml", vec!["conditions.depth"]),
        ("no_canny.toml", vec!["conditions.canny"]),
        ("no_action.toml", vec!["conditions.traj"]),
        ("no_rays.toml", vec!["conditions.rays"]),
        ("no_dropout.toml", vec!["conditions.all_dropout", "conditions.canny_dropout", "conditions.depth_dropout"]),
    ] {
        let mut d = vec![];
        diff(&paper, &get(file), "", &mut d);
        d.retain(|k| k != "run.name");
        d.sort();
        assert_eq!(d, changed, "{file}");
    }
}
