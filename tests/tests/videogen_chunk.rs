//! The video-generation pieces compose: the fixture VAE encodes a memory frame and a future
//! clip, the fixture DiT samples a chunk over them with zero conditions (6 Euler steps, memory
//! frames replaced), the VAE decodes it. Checks shapes, finiteness, the memory latent kept, and
//! that the conditioning reaches the output (other conditions, other video).

use burn::backend::Flex;
use burn::prelude::*;
use models::diffusion::{FlowMatch, sampler::sample};
use models::vae::{KEYS as VAE_KEYS, WanVaeConfig};
use models::videogen::dit::BlockConfig;
use models::videogen::embed::EmbedConfig;
use models::videogen::model::{CosmosMvConfig, keys};

#[test]
fn vae_dit_and_sampler_generate_a_chunk() {
    let fx = r2e2r_tests::fixtures_dir();
    let dev = Default::default();
    let vcfg = WanVaeConfig {
        base_dim: 8,
        z_dim: 16,
        dim_mult: vec![1, 2, 4, 4],
        num_res_blocks: 2,
        temperal_downsample: vec![false, true, true],
        latents_mean: vec![0.0; 16],
        latents_std: vec![1.0; 16],
    };
    let mut vae = vcfg.init::<Flex>(&dev);
    models::import::load_safetensors_mapped(&mut vae, &fx.join("wan_vae_tiny/weights.safetensors"), "", VAE_KEYS, &[])
        .unwrap();
    let mc = CosmosMvConfig {
        embed: EmbedConfig { in_channels: 32, hidden: 32, patch: [1, 2, 2], concat_padding_mask: true, views: Some(3) },
        block: BlockConfig { hidden: 32, heads: 2, text_dim: 16, lora: 8, mlp_ratio: 4.0, cross_view_every: 3 },
        num_layers: 4,
        out_channels: 16,
        rope_scale: [1.0, 3.0, 3.0],
    };
    let mut dit = mc.init::<Flex>(&dev);
    models::import::load_safetensors_mapped(&mut dit, &fx.join("cosmos_mv_tiny/weights.safetensors"), "", &keys(), &[])
        .unwrap();
    // 3 views: one memory frame (encoded alone) + a 5-frame future clip (→ 2 latent frames), 64×64.
    // One noise draw for both runs, so only the conditions differ.
    let eps0 = Tensor::<Flex, 5>::random([3, 16, 3, 8, 8], burn::tensor::Distribution::Normal(0.0, 1.0), &dev);
    let run = |seed: f32, cond_value: f32| {
        let mem_rgb = Tensor::<Flex, 5>::ones([3, 3, 1, 64, 64], &dev).mul_scalar(0.3 * seed);
        let (mem, _) = vae.encode(mem_rgb);
        let (vb, zc, _, h, w) = (3, 16, 1, mem.dims()[3], mem.dims()[4]);
        let eps = eps0.clone();
        assert_eq!(eps.dims(), [vb, zc, 3, h, w]);
        let cond = Tensor::<Flex, 5>::ones([vb, 15, 3, h, w], &dev).mul_scalar(cond_value);
        let mut mask = Tensor::<Flex, 5>::zeros([vb, 1, 3, h, w], &dev);
        mask = mask.slice_assign([0..vb, 0..1, 0..1, 0..h, 0..w], Tensor::ones([vb, 1, 1, h, w], &dev));
        let text = Tensor::<Flex, 3>::zeros([1, 8, 16], &dev);
        let pad = Tensor::<Flex, 4>::zeros([1, 1, h, w], &dev);
        let z = sample(&FlowMatch::cosmos(), 6, eps, &mem, |inp, t| {
            let x = Tensor::cat(vec![inp, cond.clone()], 1);
            let tt: Vec<f32> = (0..vb).flat_map(|_| t.iter().map(|v| *v as f32)).collect();
            let tt = Tensor::<Flex, 1>::from_floats(tt.as_slice(), &dev).reshape([vb, t.len()]);
            dit.forward(&mc, x, mask.clone(), tt, text.clone(), Some(pad.clone()), 3, Some(30.0)).0
        });
        (mem, z.clone(), vae.decode(z))
    };
    let (mem, z, video) = run(1.0, 0.0);
    assert_eq!(z.dims(), [3, 16, 3, 8, 8]);
    assert_eq!(video.dims(), [3, 3, 9, 64, 64], "1 + 4·(3 − 1) frames at 8× the latent size");
    assert!(!z.clone().is_nan().any().into_scalar());
    // The decoder is causal: the first decoded frame is the memory latent's own decode.
    let alone = vae.decode(mem.clone());
    let d0 = (video.clone().narrow(2, 0, 1) - alone).abs().max().into_scalar();
    assert!(d0 < 1e-4, "first frame differs from the memory latent's decode by {d0}");
    assert_eq!((z.clone().narrow(2, 0, 1) - mem).abs().max().into_scalar(), 0.0, "the memory latent is kept");
    // Other conditions change the generated future frames.
    let (_, z2, _) = run(1.0, 0.5);
    let diff = (z.narrow(2, 1, 2) - z2.narrow(2, 1, 2)).abs().mean().into_scalar();
    assert!(diff > 1e-3, "conditions had no effect ({diff})");
}
