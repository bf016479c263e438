//! Host kernels of the DiT's elementwise chains, forward and backward, on f32 buffers in
//! logical order (the autodiff nodes and the dispatch are in `modulate_grad`):
//!
//! - `ada_norm`: `y = LN(x)·(1 + scale[g]) + shift[g]`, a non-affine LayerNorm over the last
//!   axis of `x` `[G, R, D]` modulated per group (a latent frame: its R tokens share the
//!   frame's adaLN shift and scale `[G, D]`). Backward, with `x̂ = (x − μ)·ρ`, `ρ = 1/σ`:
//!   `dshift = Σ_r dy`, `dscale = Σ_r dy·x̂`, `dx = ρ·(dx̂ − mean(dx̂) − x̂·mean(dx̂·x̂))`,
//!   `dx̂ = dy·(1 + scale)`.
//! - `gated_add`: `x + gate[g]·f`; `dx = dy`, `df = gate·dy`, `dgate = Σ_r dy·f`.
//! - `qk_norm_rope`: per-head RMS norm with weight `w` then rotate-half RoPE, from the
//!   projection's token layout `[B, L, H·hd]` to attention's `[B, H, L, hd]`; the tables
//!   `[P, hd]` are indexed by `l mod P` (P = L, or one view's length when the views' tokens
//!   are concatenated). `n = y·ρ·w`, `ρ = (mean(y²) + ε)^(−1/2)`,
//!   `o = n·cos + rot(n)·sin`, `rot(n) = [−n₂, n₁]`; backward `dn = do·cos + rotᵀ(do·sin)`,
//!   `rotᵀ(g) = [g₂, −g₁]`, `dw = Σ dn·y·ρ`, `dy = ρ·w·dn − y·ρ³·mean(dn·w·y)`.
//!
//! Each runs on all cores; the sums run in eight lanes (so results differ from burn's ops by
//! rounding only, checked in `modulate_grad`'s tests).

use super::pool::{SendPtr, threads_for};
pub(crate) use super::rows::{Heads, INLINE_FLOATS, par_groups, par_slots, sum2};

/// `x` `[g, r, d]` with per-group `[g, d]` modulation.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Groups {
    pub g: usize,
    pub r: usize,
    pub d: usize,
}

/// Mean and 1/σ of a row (two passes, as `LN`).
#[inline]
fn row_stats(x: &[f32], eps: f32) -> (f32, f32) {
    let n = x.len() as f32;
    let mean = sum2(x, x, |a, _| a) / n;
    let var = sum2(x, x, |a, _| (a - mean) * (a - mean)) / n;
    (mean, 1.0 / (var + eps).sqrt())
}

/// `ada_norm` forward: `y` and each row's `(μ, ρ)`.
pub(crate) fn ada_norm(x: &[f32], shift: &[f32], scale: &[f32], z: Groups, eps: f32) -> (Vec<f32>, Vec<f32>) {
    let Groups { g, r, d } = z;
    assert!(
        x.len() == g * r * d && shift.len() == g * d && scale.len() == g * d,
        "ada_norm buffers do not match {z:?}"
    );
    let (mut y, mut stats) = (vec![0f32; g * r * d], vec![0f32; g * r * 2]);
    par_groups(g, &mut [(&mut y, r * d), (&mut stats, r * 2)], |gs, out| {
        let [y, st] = out else { unreachable!() };
        for (k, gi) in gs.enumerate() {
            let (sh, sc) = (&shift[gi * d..(gi + 1) * d], &scale[gi * d..(gi + 1) * d]);
            for ri in 0..r {
                let row = &x[(gi * r + ri) * d..(gi * r + ri + 1) * d];
                let (mean, rho) = row_stats(row, eps);
                let o = &mut y[(k * r + ri) * d..(k * r + ri + 1) * d];
                for j in 0..d {
                    o[j] = (row[j] - mean) * rho * (1.0 + sc[j]) + sh[j];
                }
                st[(k * r + ri) * 2] = mean;
                st[(k * r + ri) * 2 + 1] = rho;
            }
        }
    });
    (y, stats)
}

/// `ada_norm` backward: `(dx, dshift, dscale)`.
pub(crate) fn ada_norm_grad(x: &[f32], scale: &[f32], stats: &[f32], dy: &[f32], z: Groups) -> [Vec<f32>; 3] {
    let Groups { g, r, d } = z;
    assert!(
        dy.len() == g * r * d && x.len() == dy.len() && stats.len() == g * r * 2,
        "ada_norm grads do not match {z:?}"
    );
    let (mut dx, mut dsh, mut dsc) = (vec![0f32; g * r * d], vec![0f32; g * d], vec![0f32; g * d]);
    par_groups(g, &mut [(&mut dx, r * d), (&mut dsh, d), (&mut dsc, d)], |gs, out| {
        let [dx, dsh, dsc] = out else { unreachable!() };
        let mut xh = vec![0f32; d];
        let mut dxh = vec![0f32; d];
        for (k, gi) in gs.enumerate() {
            let sc = &scale[gi * d..(gi + 1) * d];
            for ri in 0..r {
                let o = (gi * r + ri) * d;
                let (mean, rho) = (stats[(gi * r + ri) * 2], stats[(gi * r + ri) * 2 + 1]);
                let (row, gy) = (&x[o..o + d], &dy[o..o + d]);
                for j in 0..d {
                    xh[j] = (row[j] - mean) * rho;
                    dxh[j] = gy[j] * (1.0 + sc[j]);
                    dsh[k * d + j] += gy[j];
                    dsc[k * d + j] += gy[j] * xh[j];
                }
                let a = sum2(&dxh, &dxh, |u, _| u) / d as f32;
                let b = sum2(&dxh, &xh, |u, v| u * v) / d as f32;
                let out = &mut dx[(k * r + ri) * d..(k * r + ri + 1) * d];
                for j in 0..d {
                    out[j] = rho * (dxh[j] - a - xh[j] * b);
                }
            }
        }
    });
    [dx, dsh, dsc]
}

/// `gated_add` forward.
pub(crate) fn gated_add(x: &[f32], gate: &[f32], f: &[f32], z: Groups) -> Vec<f32> {
    let Groups { g, r, d } = z;
    assert!(x.len() == g * r * d && f.len() == x.len() && gate.len() == g * d, "gated_add buffers do not match {z:?}");
    let mut y = vec![0f32; g * r * d];
    par_groups(g, &mut [(&mut y, r * d)], |gs, out| {
        let base = gs.start * r * d;
        for gi in gs {
            let ga = &gate[gi * d..(gi + 1) * d];
            for ri in 0..r {
                let o = (gi * r + ri) * d;
                let dst = &mut out[0][o - base..o - base + d];
                for j in 0..d {
                    dst[j] = x[o + j] + ga[j] * f[o + j];
                }
            }
        }
    });
    y
}

/// `gated_add` backward: `(df, dgate)` (`dx` is `dy`).
pub(crate) fn gated_add_grad(gate: &[f32], f: &[f32], dy: &[f32], z: Groups) -> [Vec<f32>; 2] {
    let Groups { g, r, d } = z;
    assert!(dy.len() == g * r * d && f.len() == dy.len() && gate.len() == g * d, "gated_add grads do not match {z:?}");
    let (mut df, mut dgate) = (vec![0f32; g * r * d], vec![0f32; g * d]);
    par_groups(g, &mut [(&mut df, r * d), (&mut dgate, d)], |gs, out| {
        let [df, dg] = out else { unreachable!() };
        let base = gs.start;
        for gi in gs {
            let ga = &gate[gi * d..(gi + 1) * d];
            for ri in 0..r {
                let o = (gi * r + ri) * d;
                let lo = ((gi - base) * r + ri) * d;
                for j in 0..d {
                    df[lo + j] = ga[j] * dy[o + j];
                    dg[(gi - base) * d + j] += dy[o + j] * f[o + j];
                }
            }
        }
    });
    [df, dgate]
}

/// RoPE tables `[P, hd]`, row `l mod P` for token `l`.
pub(crate) struct Rope<'a> {
    pub cos: &'a [f32],
    pub sin: &'a [f32],
}

/// `qk_norm_rope` forward: the output `[B, H, L, hd]` and ρ per `(b, h, l)`.
pub(crate) fn qk_norm_rope(y: &[f32], w: &[f32], rope: Option<Rope>, z: Heads, eps: f32) -> (Vec<f32>, Vec<f32>) {
    let Heads { b, l, h, hd } = z;
    assert!(y.len() == b * l * h * hd && w.len() == hd && hd % 2 == 0, "qk_norm_rope buffers do not match {z:?}");
    let (mut out, mut rho) = (vec![0f32; y.len()], vec![0f32; b * h * l]);
    let half = hd / 2;
    par_groups(b * h, &mut [(&mut out, l * hd), (&mut rho, l)], |bhs, o| {
        let [out, rh] = o else { unreachable!() };
        let mut n = vec![0f32; hd];
        for (k, bh) in bhs.enumerate() {
            let (bi, hi) = (bh / h, bh % h);
            for li in 0..l {
                let row = &y[((bi * l + li) * h + hi) * hd..][..hd];
                let p = 1.0 / (sum2(row, row, |a, _| a * a) / hd as f32 + eps).sqrt();
                rh[k * l + li] = p;
                let dst = &mut out[(k * l + li) * hd..][..hd];
                for j in 0..hd {
                    n[j] = row[j] * p * w[j];
                }
                match &rope {
                    Some(t) => {
                        let pl = t.cos.len() / hd;
                        let (c, s) = (&t.cos[(li % pl) * hd..][..hd], &t.sin[(li % pl) * hd..][..hd]);
                        for j in 0..half {
                            dst[j] = n[j] * c[j] - n[j + half] * s[j];
                            dst[j + half] = n[j + half] * c[j + half] + n[j] * s[j + half];
                        }
                    }
                    None => dst.copy_from_slice(&n),
                }
            }
        }
    });
    (out, rho)
}

/// `qk_norm_rope` backward: `(dy` `[B, L, H·hd]`, `dw)` from `dout` `[B, H, L, hd]`.
pub(crate) fn qk_norm_rope_grad(
    y: &[f32],
    w: &[f32],
    rope: Option<Rope>,
    rho: &[f32],
    dout: &[f32],
    z: Heads,
) -> (Vec<f32>, Vec<f32>) {
    let Heads { b, l, h, hd } = z;
    assert!(
        dout.len() == y.len() && y.len() == b * l * h * hd && rho.len() == b * h * l,
        "qk_norm_rope grads do not match {z:?}"
    );
    let half = hd / 2;
    let mut dy = vec![0f32; y.len()];
    let dyp = SendPtr(dy.as_mut_ptr());
    let t = if dout.len() < INLINE_FLOATS { 1 } else { threads_for(b * h) };
    let mut dws = vec![0f32; t * hd];
    // One dw row per thread, summed after: a thread's (b, h) blocks are one run of `par_groups`.
    let per = (b * h).div_ceil(t);
    par_slots(t, &mut [(&mut dws, hd)], |slots, o| {
        let dw = &mut o[0];
        let dyp = &dyp;
        let mut dn = vec![0f32; hd];
        for bh in slots.start * per..(slots.end * per).min(b * h) {
            let (bi, hi) = (bh / h, bh % h);
            for li in 0..l {
                let g = &dout[(bh * l + li) * hd..][..hd];
                match &rope {
                    Some(tab) => {
                        let pl = tab.cos.len() / hd;
                        let (c, s) = (&tab.cos[(li % pl) * hd..][..hd], &tab.sin[(li % pl) * hd..][..hd]);
                        for j in 0..half {
                            dn[j] = g[j] * c[j] + g[j + half] * s[j + half];
                            dn[j + half] = g[j + half] * c[j + half] - g[j] * s[j];
                        }
                    }
                    None => dn.copy_from_slice(g),
                }
                let off = ((bi * l + li) * h + hi) * hd;
                let row = &y[off..off + hd];
                let p = rho[bh * l + li];
                for j in 0..hd {
                    dw[j] += dn[j] * row[j] * p;
                    dn[j] *= w[j];
                }
                let m = sum2(&dn, row, |a, v| a * v) / hd as f32;
                for j in 0..hd {
                    // SAFETY: each (b, l, h) row of dy is written by the one thread owning (b, h).
                    unsafe { *dyp.0.add(off + j) = p * dn[j] - row[j] * p * p * p * m };
                }
            }
        }
    });
    let mut dw = vec![0f32; hd];
    for r in dws.chunks(hd) {
        for j in 0..hd {
            dw[j] += r[j];
        }
    }
    (dy, dw)
}
