//! The `r2e2r_2b()` preset has exactly the parameter names and shapes of the authors' video
//! model (`shared/specs/videogen-dit-keys.txt`: 570 keys, 1.97 B parameters), and `ge_sim_2b()`
//! differs only in the patch embedding ([2048, 108]). Linear weights are lazy, so nothing large is
//! allocated.

use burn::backend::Flex;
use models::vggt::keys::upstream_param_shapes;
use models::videogen::model::CosmosMvConfig;
use std::collections::BTreeMap;

fn spec() -> BTreeMap<String, Vec<usize>> {
    let p = r2e2r_tests::specs_dir().join("videogen-dit-keys.txt");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let mut block0 = vec![];
    let mut out = BTreeMap::new();
    for line in text.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()) {
        let (name, rest) = line.split_once(' ').unwrap();
        let shape: Vec<usize> = rest[rest.find('[').unwrap() + 1..rest.find(']').unwrap()]
            .split(',')
            .map(|s| s.trim().parse().unwrap())
            .collect();
        if let Some(k) = name.strip_prefix("transformer_blocks.0.") {
            block0.push((k.to_string(), shape.clone()));
        }
        out.insert(name.to_string(), shape);
    }
    // "transformer_blocks.{1..27}.* repeat the transformer_blocks.0.* keys and shapes".
    let layers = text
        .lines()
        .find_map(|l| {
            l.split("transformer_blocks.{1..")
                .nth(1)
                .and_then(|r| r.split('}').next())
                .and_then(|n| n.parse::<usize>().ok())
        })
        .expect("the repeat line");
    for i in 1..=layers {
        for (k, s) in &block0 {
            out.insert(format!("transformer_blocks.{i}.{k}"), s.clone());
        }
    }
    out
}

fn ours(cfg: &CosmosMvConfig) -> BTreeMap<String, Vec<usize>> {
    let m = cfg.init::<Flex>(&Default::default());
    upstream_param_shapes::<Flex, _>(&m).into_iter().map(|(k, s)| (CosmosMvConfig::upstream_name(&k), s)).collect()
}

#[test]
fn presets_match_the_authors_key_list() {
    let want = spec();
    assert_eq!(want.len(), 570, "the spec's num_keys");
    let got = ours(&CosmosMvConfig::r2e2r_2b(3));
    let missing: Vec<&String> = want.keys().filter(|k| !got.contains_key(*k)).collect();
    let extra: Vec<&String> = got.keys().filter(|k| !want.contains_key(*k)).collect();
    assert!(missing.is_empty() && extra.is_empty(), "missing {missing:?}\nextra {extra:?}");
    for (k, s) in &want {
        assert_eq!(&got[k], s, "{k}");
    }
    let n: usize = got.values().map(|s| s.iter().product::<usize>()).sum();
    assert_eq!(n, 1_969_131_520, "the spec's parameter count");
    let ge = ours(&CosmosMvConfig::ge_sim_2b(3));
    let differ: Vec<&String> = want.keys().filter(|k| ge[*k] != want[*k]).collect();
    assert_eq!(differ, vec!["patch_embed.proj.weight"]);
    assert_eq!(ge["patch_embed.proj.weight"], vec![2048, 108]);
}
