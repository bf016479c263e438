//! The bilinear resize of `[planes, h, w]` buffers and its adjoint (PyTorch's
//! `F.interpolate(mode="bilinear")` maths, taps from `nn::resize::taps`), planes in parallel.
//! Backend-free: Flex (`bilinear`) and the tch backends (`nn::tch::unary`) run them.

use super::pool::par_chunks;
use crate::nn::resize::taps;

type Taps = Vec<(usize, usize, f32)>;

/// The resize's geometry: input plane `h`×`w`, output `oh`×`ow`, and the taps per axis.
#[derive(Debug, Clone)]
pub(crate) struct Plan {
    pub planes: usize,
    pub h: usize,
    pub w: usize,
    pub oh: usize,
    pub ow: usize,
    ty: Taps,
    tx: Taps,
}

impl Plan {
    pub(crate) fn new([n, c, h, w]: [usize; 4], oh: usize, ow: usize, align_corners: bool) -> Self {
        Plan { planes: n * c, h, w, oh, ow, ty: taps(oh, h, align_corners), tx: taps(ow, w, align_corners) }
    }
}

/// The forward: `src` `[planes, h, w]` → `out` `[planes, oh, ow]` (every element written).
pub(crate) fn resize_into(src: &[f32], p: &Plan, out: &mut [f32]) {
    let (h, w, ow) = (p.h, p.w, p.ow);
    assert!(src.len() == p.planes * h * w && out.len() == p.planes * p.oh * ow, "bilinear buffers");
    par_chunks(out, p.oh * ow, |i, plane| {
        let src = &src[i * h * w..][..h * w];
        let mut row = vec![0f32; w];
        for (oy, &(y0, y1, fy)) in p.ty.iter().enumerate() {
            let (r0, r1) = (&src[y0 * w..][..w], &src[y1 * w..][..w]);
            for ((d, &a), &b) in row.iter_mut().zip(r0).zip(r1) {
                *d = a + fy * (b - a);
            }
            for (o, &(x0, x1, fx)) in plane[oy * ow..][..ow].iter_mut().zip(&p.tx) {
                *o = row[x0] + fx * (row[x1] - row[x0]);
            }
        }
    });
}

/// The adjoint: `dy` `[planes, oh, ow]` → `dx` `[planes, h, w]` (overwritten, whatever it held).
pub(crate) fn resize_t_into(dy: &[f32], p: &Plan, dx: &mut [f32]) {
    let (w, oh, ow) = (p.w, p.oh, p.ow);
    assert!(dy.len() == p.planes * oh * ow && dx.len() == p.planes * p.h * w, "bilinear buffers");
    par_chunks(dx, p.h * w, |i, plane| {
        plane.fill(0.0);
        let dy = &dy[i * oh * ow..][..oh * ow];
        let mut row = vec![0f32; w];
        for (oy, &(y0, y1, fy)) in p.ty.iter().enumerate() {
            row.fill(0.0);
            for (&g, &(x0, x1, fx)) in dy[oy * ow..][..ow].iter().zip(&p.tx) {
                row[x0] += g - fx * g;
                row[x1] += fx * g;
            }
            for (d, &r) in plane[y0 * w..][..w].iter_mut().zip(&row) {
                *d += r - fy * r;
            }
            for (d, &r) in plane[y1 * w..][..w].iter_mut().zip(&row) {
                *d += fy * r;
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `⟨resize(x), y⟩ = ⟨x, resize_t(y)⟩` (the adjoint), and a stale `dx` is overwritten.
    #[test]
    fn the_adjoint_is_the_transpose_of_the_resize() {
        for (ac, (oh, ow)) in [(true, (11, 9)), (false, (3, 4)), (false, (8, 13))] {
            let p = Plan::new([2, 3, 5, 7], oh, ow, ac);
            let x: Vec<f32> = (0..p.planes * 35).map(|i| ((i * 37 % 101) as f32 - 50.0) / 25.0).collect();
            let y: Vec<f32> = (0..p.planes * oh * ow).map(|i| ((i * 53 % 89) as f32 - 44.0) / 20.0).collect();
            let (mut rx, mut ty) = (vec![0f32; y.len()], vec![7f32; x.len()]);
            resize_into(&x, &p, &mut rx);
            resize_t_into(&y, &p, &mut ty);
            let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(a, b)| (a * b) as f64).sum::<f64>();
            let (l, r) = (dot(&rx, &y), dot(&x, &ty));
            assert!((l - r).abs() <= 1e-4 * l.abs().max(1.0), "{l} vs {r} ({oh}×{ow}, align_corners {ac})");
        }
    }
}
