//! The whole multi-view DiT forward (`MultiViewCosmosTransformer3DModel`), keys as diffusers
//! writes them (remaps: `view_ada.1` → `view_ada`, `to_out.0`, `ff.net.{0.proj,2}`).

use super::checkpoint::{BlockInputs, DitRunner};
use super::dit::{AdaLnLora, BlockConfig, CosmosBlock, OutHead, Taps, unpatchify};
use super::embed::{EmbedConfig, PatchEmbed, TimeEmbed, patchify, time, view};
use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;

#[derive(Clone, Debug, PartialEq)]
pub struct CosmosMvConfig {
    pub embed: EmbedConfig,
    pub block: BlockConfig,
    pub num_layers: usize,
    pub out_channels: usize,
    pub rope_scale: [f64; 3],
}

#[derive(Module, Debug)]
pub struct CosmosMvDit<B: Backend> {
    pub patch_embed: PatchEmbed<B>,
    pub time_embed: TimeEmbed<B>,
    pub view_embed: Option<Param<Tensor<B, 2>>>,
    pub view_ada: Option<Linear<B>>,
    pub transformer_blocks: Vec<CosmosBlock<B>>,
    pub norm_out: AdaLnLora<B>,
    pub proj_out: Linear<B>,
}

/// Every remap the checkpoint needs.
pub fn keys() -> Vec<(&'static str, &'static str)> {
    super::embed::KEYS.iter().chain(super::dit::KEYS).copied().collect()
}

/// Intermediate tensors for parity checks.
pub struct Trace<B: Backend> {
    pub patch_tokens: Tensor<B, 5>,
    pub blocks: Vec<(Taps<B>, Tensor<B, 3>)>,
    pub norm_out: Tensor<B, 3>,
    pub proj_out: Tensor<B, 3>,
}

impl CosmosMvConfig {
    fn sized(
        in_channels: usize,
        hidden: usize,
        heads: usize,
        layers: usize,
        text_dim: usize,
        lora: usize,
        views: Option<usize>,
    ) -> Self {
        CosmosMvConfig {
            embed: EmbedConfig { in_channels, hidden, patch: [1, 2, 2], concat_padding_mask: true, views },
            block: BlockConfig { hidden, heads, text_dim, lora, mlp_ratio: 4.0, cross_view_every: 3 },
            num_layers: layers,
            out_channels: 16,
            rope_scale: [1.0, 3.0, 3.0],
        }
    }
    /// The authors' video model: 32 input channels (16 VAE + 3 trajectory + 6 ray + 1 padding-mask
    /// slot + 3 depth + 3 Canny, with the condition mask inside), 16 × 128 heads, 28 blocks.
    pub fn r2e2r_2b(views: usize) -> Self {
        Self::sized(32, 2048, 16, 28, 1024, 256, Some(views))
    }
    /// GE-Sim's released transformer (26 input channels).
    pub fn ge_sim_2b(views: usize) -> Self {
        Self::sized(26, 2048, 16, 28, 1024, 256, Some(views))
    }
    /// A CPU-sized model with the same structure (two cross-view blocks of four).
    pub fn tiny(views: usize) -> Self {
        Self::sized(32, 64, 2, 4, 64, 16, Some(views))
    }
    /// The CPU model on pixel "latents" (no VAE): RGB in [−1, 1] plus the 15 condition
    /// channels and the condition mask (19 in), 4×4 pixel patches, 3 out. The width (64) must
    /// stay above a patch's output values (4·4·3 = 48): with 8×8 patches (192 values) the
    /// velocity's noise part cannot pass the bottleneck and the loss stalls at ~2/3 of its
    /// start (measured).
    pub fn tiny_pixel(views: usize) -> Self {
        let mut c = Self::sized(19, 64, 2, 4, 64, 16, Some(views));
        c.embed.patch = [1, 4, 4];
        c.out_channels = 3;
        c
    }
    /// The shipped CPU video model (`configs/videogen/synth_64.toml`): pixel "latents" in 8×8
    /// patches (48 tokens per 48×64 frame), 128 wide (4 heads of 32), 4 blocks. Its head is
    /// meant for `model.prediction = "residual"`, which makes most of a patch's 192 output
    /// values zero (the static scene) and leaves the width to what moves.
    pub fn small_pixel(views: usize) -> Self {
        let mut c = Self::sized(19, 128, 4, 4, 64, 16, Some(views));
        c.embed.patch = [1, 8, 8];
        c.out_channels = 3;
        c
    }
    /// From a diffusers `config.json` of the transformer (the checkpoint's own, or a fixture's);
    /// `views` when the file does not say (`_call.n_view`).
    pub fn from_diffusers_json(path: &std::path::Path, views: usize) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let u = |k: &str| {
            v[k].as_u64().map(|x| x as usize).ok_or_else(|| format!("{}: missing field `{k}`", path.display()))
        };
        let arr = |k: &str| -> Result<Vec<f64>, String> {
            v[k].as_array()
                .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
                .ok_or_else(|| format!("{}: missing field `{k}`", path.display()))
        };
        let (patch, rs) = (arr("patch_size")?, arr("rope_scale")?);
        if patch.len() != 3 || rs.len() != 3 {
            return Err(format!("{}: `patch_size` and `rope_scale` need 3 entries", path.display()));
        }
        let heads = u("num_attention_heads")?;
        let hidden = heads * u("attention_head_dim")?;
        let views = v["_call"]["n_view"].as_u64().map_or(views, |x| x as usize);
        Ok(CosmosMvConfig {
            embed: EmbedConfig {
                in_channels: u("in_channels")?,
                hidden,
                patch: [patch[0] as usize, patch[1] as usize, patch[2] as usize],
                concat_padding_mask: v["concat_padding_mask"].as_bool().unwrap_or(true),
                views: v["use_view_embed"].as_bool().unwrap_or(true).then_some(views),
            },
            block: BlockConfig {
                hidden,
                heads,
                text_dim: u("text_embed_dim")?,
                lora: u("adaln_lora_dim")?,
                mlp_ratio: v["mlp_ratio"].as_f64().unwrap_or(4.0),
                cross_view_every: 3,
            },
            num_layers: u("num_layers")?,
            out_channels: u("out_channels")?,
            rope_scale: [rs[0], rs[1], rs[2]],
        })
    }
    /// A preset by name: `r2e2r_2b`, `ge_sim_2b`, `tiny`, or `json:<config.json>`.
    pub fn preset(name: &str, views: usize) -> Result<Self, String> {
        match name {
            "r2e2r_2b" => Ok(Self::r2e2r_2b(views)),
            "ge_sim_2b" => Ok(Self::ge_sim_2b(views)),
            "tiny" => Ok(Self::tiny(views)),
            "tiny_pixel" => Ok(Self::tiny_pixel(views)),
            "small_pixel" => Ok(Self::small_pixel(views)),
            o => match o.strip_prefix("json:") {
                Some(p) => Self::from_diffusers_json(std::path::Path::new(p), views),
                None => Err(format!(
                    "preset `{o}` is not known (r2e2r_2b, ge_sim_2b, tiny, tiny_pixel, small_pixel, json:<config.json>)"
                )),
            },
        }
    }
    /// Upstream parameter name of one of ours (the inverse of `keys()`).
    pub fn upstream_name(ours: &str) -> String {
        ours.replace("view_ada.", "view_ada.1.")
            .replace(".to_out.", ".to_out.0.")
            .replace(".ff.proj_in.", ".ff.net.0.proj.")
            .replace(".ff.proj_out.", ".ff.net.2.")
    }
    pub fn init<B: Backend>(&self, device: &B::Device) -> CosmosMvDit<B> {
        let e = self.embed.init::<B>(device);
        let head: OutHead<B> =
            self.block.init_head(self.out_channels * self.embed.patch.iter().product::<usize>(), device);
        CosmosMvDit {
            patch_embed: e.patch_embed,
            time_embed: e.time_embed,
            view_embed: e.view_embed,
            view_ada: e.view_ada,
            transformer_blocks: (0..self.num_layers).map(|_| self.block.init(device)).collect(),
            norm_out: head.norm_out,
            proj_out: head.proj_out,
        }
    }
}

impl<B: Backend> CosmosMvDit<B> {
    /// `x` `[B·V, C, T, H, W]` (latents + conditions), `cond_mask` `[B·V, 1, T, H, W]`, `t`
    /// `[B·V, T]` per-frame timesteps, `text` `[B, L, text_dim]`, `padding` `[1, 1, Hp, Wp]`;
    /// returns the velocity `[B·V, C_out, T, H, W]` and the trace.
    pub fn forward(
        &self,
        cfg: &CosmosMvConfig,
        x: Tensor<B, 5>,
        cond_mask: Tensor<B, 5>,
        t: Tensor<B, 2>,
        text: Tensor<B, 3>,
        padding: Option<Tensor<B, 4>>,
        views: usize,
        fps: Option<f64>,
    ) -> (Tensor<B, 5>, Trace<B>) {
        self.forward_with(cfg, x, cond_mask, t, text, padding, views, fps, &mut crate::nn::staged::Plain)
    }
    /// [`Self::forward`] with the blocks run by `blocks`: with
    /// [`crate::nn::staged::Staged`] (gradient checkpointing) call its `backward` after the
    /// loss's; the trace then has no per-block entries.
    pub fn forward_with(
        &self,
        cfg: &CosmosMvConfig,
        x: Tensor<B, 5>,
        cond_mask: Tensor<B, 5>,
        t: Tensor<B, 2>,
        text: Tensor<B, 3>,
        padding: Option<Tensor<B, 4>>,
        views: usize,
        fps: Option<f64>,
        blocks: &mut dyn DitRunner<B>,
    ) -> (Tensor<B, 5>, Trace<B>) {
        let dev = x.device();
        let [bv, _, nt, _, _] = x.dims();
        let d = cfg.embed.hidden;
        let tokens = patchify(&self.patch_embed, &cfg.embed, x, cond_mask, padding);
        let [_, tp, hp, wp, _] = tokens.dims();
        let l = tp * hp * wp;
        let heads = cfg.block.heads;
        let (cos, sin) = super::rope::tables(d / heads, tp, hp, wp, fps, cfg.rope_scale);
        let cos = Tensor::<B, 1>::from_floats(cos.as_slice(), &dev).reshape([l, d / heads]);
        let sin = Tensor::<B, 1>::from_floats(sin.as_slice(), &dev).reshape([l, d / heads]);
        let (temb, et) = time(&self.time_embed, t.reshape([bv * nt]), d);
        let mut temb = temb.reshape([bv, nt, 3 * d]);
        if let Some(v) = view(self.view_embed.as_ref(), self.view_ada.as_ref(), bv) {
            temb = temb + v.reshape([bv, 1, 3 * d]);
        }
        // One modulation row per latent frame (tokens in (t, h, w) order; p_t = 1).
        let et = et.reshape([bv, nt, d]);
        let (temb, et, text) = (blocks.share(temb), blocks.share(et), blocks.share(text));
        let mut h = tokens.clone().reshape([bv, l, d]);
        let mut trace = vec![];
        for (i, b) in self.transformer_blocks.iter().enumerate() {
            let cross_view = i % cfg.block.cross_view_every == 0;
            let a = BlockInputs { et: &et, temb: &temb, rope: (&cos, &sin), text: &text, heads, views, cross_view };
            let (nh, taps) = blocks.block(b, h, &a);
            h = nh;
            if let Some(taps) = taps {
                trace.push((taps, h.clone()));
            }
        }
        let head = OutHead { norm_out: self.norm_out.clone(), proj_out: self.proj_out.clone() };
        let (norm_out, proj_out) = head.forward(h, et, temb);
        let out = unpatchify(proj_out.clone(), [tp, hp, wp], cfg.embed.patch, cfg.out_channels);
        (out, Trace { patch_tokens: tokens, blocks: trace, norm_out, proj_out })
    }
}
