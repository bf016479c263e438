//! Tiled encode/decode as released (`enable_tiling`): overlapping spatial tiles of
//! `tile` px at `stride` px, each run through the whole clip, blended with the tile above and the
//! tile to the left by a linear cross-fade over `tile − stride` (output units), in place and in
//! raster order like the reference, each cropped to the stride, concatenated, cropped to the
//! output size. The tiled decode does not clamp.

use super::WanVae;
use burn::prelude::*;

/// Sample-space tiling (the released 256/192; the fixture uses 32/24).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tiling {
    pub tile: usize,
    pub stride: usize,
}

impl Default for Tiling {
    fn default() -> Self {
        Tiling { tile: 256, stride: 192 }
    }
}

/// A host copy of a `[B, C, T, H, W]` tile.
struct Host {
    dims: [usize; 5],
    v: Vec<f32>,
}

impl Host {
    fn of<B: Backend>(t: Tensor<B, 5>) -> Host {
        Host { dims: t.dims(), v: t.into_data().to_vec::<f32>().expect("the tensor holds f32") }
    }
    fn at(&self, n: usize, y: usize, x: usize) -> usize {
        let [_, _, _, h, w] = self.dims;
        (n * h + y) * w + x
    }
}

/// Blend `b` with `a` above it over `e` rows (or columns with `horizontal`).
fn blend(a: &Host, b: &mut Host, e: usize, horizontal: bool) {
    let [bb, c, t, ha, wa] = a.dims;
    let [_, _, _, hb, wb] = b.dims;
    let e = if horizontal { e.min(wa).min(wb) } else { e.min(ha).min(hb) };
    for n in 0..bb * c * t {
        for k in 0..e {
            let f = k as f32 / e as f32;
            if horizontal {
                for y in 0..hb.min(ha) {
                    let (ia, ib) = (a.at(n, y, wa - e + k), b.at(n, y, k));
                    b.v[ib] = a.v[ia] * (1.0 - f) + b.v[ib] * f;
                }
            } else {
                for x in 0..wb.min(wa) {
                    let (ia, ib) = (a.at(n, ha - e + k, x), b.at(n, k, x));
                    b.v[ib] = a.v[ia] * (1.0 - f) + b.v[ib] * f;
                }
            }
        }
    }
}

fn tiled<B: Backend>(
    x: Tensor<B, 5>,
    tile: usize,
    stride: usize,
    scale_num: usize,
    scale_den: usize,
    f: impl Fn(Tensor<B, 5>) -> Tensor<B, 5>,
) -> Tensor<B, 5> {
    let [b, _, _, h, w] = x.dims();
    let dev = x.device();
    let out = |v: usize| v * scale_num / scale_den;
    let (ot, os) = (out(tile), out(stride));
    let mut rows: Vec<Vec<Host>> = vec![];
    for i in (0..h).step_by(stride) {
        let mut row = vec![];
        for j in (0..w).step_by(stride) {
            let t = x.clone().slice([0..b, 0..x.dims()[1], 0..x.dims()[2], i..(i + tile).min(h), j..(j + tile).min(w)]);
            row.push(Host::of(f(t)));
        }
        rows.push(row);
    }
    let e = ot - os;
    for i in 0..rows.len() {
        for j in 0..rows[i].len() {
            if i > 0 {
                let (up, cur) = rows.split_at_mut(i);
                blend(&up[i - 1][j], &mut cur[0][j], e, false);
            }
            if j > 0 {
                let (left, cur) = rows[i].split_at_mut(j);
                blend(&left[j - 1], &mut cur[0], e, true);
            }
        }
    }
    // Crop each tile to the stride and assemble.
    let [_, c, t, _, _] = rows[0][0].dims;
    let (oh, ow) = (out(h), out(w));
    let mut v = vec![0f32; b * c * t * oh * ow];
    for (i, row) in rows.iter().enumerate() {
        for (j, tl) in row.iter().enumerate() {
            let [_, _, _, th, tw] = tl.dims;
            for n in 0..b * c * t {
                for y in 0..th.min(os) {
                    let gy = i * os + y;
                    if gy >= oh {
                        continue;
                    }
                    for xx in 0..tw.min(os) {
                        let gx = j * os + xx;
                        if gx < ow {
                            v[(n * oh + gy) * ow + gx] = tl.v[tl.at(n, y, xx)];
                        }
                    }
                }
            }
        }
    }
    Tensor::<B, 1>::from_floats(v.as_slice(), &dev).reshape([b, c, t, oh, ow])
}

impl<B: Backend> WanVae<B> {
    /// Tiled posterior moments.
    pub fn encode_moments_tiled(&self, x: Tensor<B, 5>, tiling: Tiling) -> Tensor<B, 5> {
        tiled(x, tiling.tile, tiling.stride, 1, 8, |t| self.encode_moments(t))
    }
    /// Tiled decode of raw latents (latent tiles of tile/8 at stride/8; not clamped).
    pub fn decode_tiled(&self, z: Tensor<B, 5>, tiling: Tiling) -> Tensor<B, 5> {
        tiled(z, tiling.tile / 8, tiling.stride / 8, 8, 1, |t| self.decode_raw(t))
    }
}
