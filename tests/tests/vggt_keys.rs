//! The `vggt_1b()` preset has exactly the parameter names and shapes of facebook/VGGT-1B
//! (`shared/specs/vggt-1b-keys.txt`), less the track head (not built; allow-listed on import).
//! No parameter is initialised (lazy shapes), so nothing large is allocated.

use burn::backend::Flex;
use models::vggt::VggtConfig;
use models::vggt::keys::upstream_param_shapes;
use std::collections::BTreeMap;

#[test]
fn vggt_1b_preset_matches_the_upstream_key_list() {
    let spec = r2e2r_tests::specs_dir().join("vggt-1b-keys.txt");
    let text = std::fs::read_to_string(&spec).unwrap_or_else(|e| panic!("{}: {e}", spec.display()));
    let mut want = BTreeMap::new();
    for line in text.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()) {
        let f: Vec<&str> = line.split('\t').collect();
        let shape: Vec<usize> = f[1]
            .trim_matches(|c| c == '[' || c == ']')
            .split(',')
            .filter(|s| !s.trim().is_empty())
            .map(|s| s.trim().parse().unwrap())
            .collect();
        if !f[0].starts_with("track_head.") {
            want.insert(f[0].to_string(), shape);
        }
    }
    assert!(want.len() > 1300, "parsed {} keys", want.len());
    let m = VggtConfig::vggt_1b().init::<Flex>(&Default::default());
    let got: BTreeMap<String, Vec<usize>> = upstream_param_shapes::<Flex, _>(&m).into_iter().collect();
    let missing: Vec<&String> = want.keys().filter(|k| !got.contains_key(*k)).collect();
    let extra: Vec<&String> = got.keys().filter(|k| !want.contains_key(*k)).collect();
    assert!(missing.is_empty() && extra.is_empty(), "missing {missing:?}\nextra {extra:?}");
    for (k, s) in &want {
        assert_eq!(&got[k], s, "{k}");
    }
}
