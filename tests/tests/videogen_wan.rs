//! `train videogen` with the real latent codec: each `wan_vae_*` fixture VAE (upstream weights,
//! loaded strictly from its folder) under the `tiny` 32-channel DiT — memory frames encoded one
//! by one, the future chunk 1 + 4k frames → 1 + k latents — trains, validates and generates.

use burn::backend::{Autodiff, Flex};
use r2e2r_tests::fixture_dirs;
use std::path::Path;
use train::videogen::trainer::{Event, train};

#[test]
fn the_wan_codec_trains_and_generates() {
    for vae in fixture_dirs("wan_vae_") {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("world");
        let sc = data::synth::SynthConfig {
            flavor: data::synth::Flavor::Real,
            episodes: 2,
            frames: 60,
            seed: 3,
            width: 96,
            height: 72,
            task_id: 9001,
            with_cup: false,
            param_layout: data::synth::ParamLayout::Beta,
            scene_seed: None,
        };
        data::synth::generate(&root, &sc, &|_, _| {}).unwrap();
        let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/videogen/synth_tiny.toml");
        let sets: Vec<String> = vec![
            format!("data.roots=[\"{}\"]", root.display()),
            format!("model.vae=\"{}\"", vae.display()),
            "model.codec=\"wan\"".into(),
            "model.preset=\"tiny\"".into(),
            "data.sample_size=[48, 64]".into(),
            "data.chunk=5".into(),
            "data.n_previous=1".into(),
            "data.sample_n_frames=12".into(),
            "data.batch_size=1".into(),
            "data.val_episodes=1".into(),
            "run.steps=2".into(),
            "run.eval_every=0".into(),
            "run.checkpoint_every=0".into(),
            "conditions.sample_steps=2".into(),
        ];
        let l = data::config::load(&base, &sets).unwrap();
        let cfg: train::videogen::config::VideogenConfig = l.parse().unwrap();
        let codec = train::videogen::trainer::codec::<Flex>(&cfg, &Default::default()).unwrap();
        assert_eq!(
            (codec.channels(), codec.latent_frames(5), codec.latent_frames(25), codec.spatial_factor()),
            (16, 2, 7, 8)
        );
        let (mut losses, mut evals) = (vec![], vec![]);
        train::<Autodiff<Flex>>(
            &cfg,
            &l.resolved(),
            &tmp.path().join("run"),
            false,
            None,
            &Default::default(),
            &mut |e| match e {
                Event::Step { loss, .. } => losses.push(*loss),
                Event::Eval { psnr, video, .. } => evals.push((*psnr, video.clone())),
                _ => {}
            },
        )
        .unwrap();
        assert_eq!(losses.len(), 2);
        assert!(losses.iter().all(|l| l.is_finite() && *l > 0.0), "{losses:?}");
        assert_eq!(evals.len(), 1);
        assert!(evals[0].0.is_finite() && evals[0].1.exists(), "{evals:?}");
        // A wrong codec/preset pairing is refused with the channel arithmetic.
        let bad: train::videogen::config::VideogenConfig =
            data::config::load(&base, &[sets.clone(), vec!["model.preset=\"tiny_pixel\"".into()]].concat())
                .unwrap()
                .parse()
                .unwrap();
        let e = train::videogen::trainer::model_config(&bad, 16).unwrap_err().to_string();
        assert!(e.contains("needs 32"), "{e}");
    }
}
