//! VGGT's per-head q/k LayerNorm followed by its 2-D RoPE, as one host op forward and backward
//! (Flex, and `Autodiff<Flex>` as one node), from the qkv projection's token layout
//! `[B, L, H·hd]` to attention's `[B, H, L, hd]`. Written out, the chain is a strided reshape
//! and copy, LayerNorm's six broadcast ops, four narrows, two negations, a concatenation and
//! two table multiplies, each walked by Flex one element at a time (mid global attention, q and
//! k: 17 ms LayerNorm + 51 ms RoPE forward, more backward).
//!
//! Per row `y` of `hd`: `x̂ = (y − μ)·ρ`, `ρ = (var(y) + ε)^(−1/2)` (biased variance),
//! `n = x̂·γ + β`; then in each half of `hd` (quarter `q = hd/4`) the rotate-half rotation
//! `o[j] = n[j]·c[j] − n[j+q]·s[j]`, `o[j+q] = n[j+q]·c[j+q] + n[j]·s[j+q]`.
//! Backward: `dn[j] = g[j]·c[j] + g[j+q]·s[j+q]`, `dn[j+q] = g[j+q]·c[j+q] − g[j]·s[j]`,
//! `dγ = Σ dn·x̂`, `dβ = Σ dn`, `dy = ρ·(dx̂ − mean(dx̂) − x̂·mean(dx̂·x̂))`, `dx̂ = dn·γ`.
//! The tables `[Bt, Ht, Lt, hd]` broadcast over `[B, H, L, hd]` (each leading size 1 or the
//! input's): row `(b mod Bt, h mod Ht, l mod Lt)`.

use super::pool::{SendPtr, threads_for};
use super::rows::{Heads, INLINE_FLOATS, par_groups, par_slots, sum2};
use std::ops::Deref;
use std::sync::Arc;

/// cos and sin tables with their leading sizes `[Bt, Ht, Lt]`, in any host buffer `V` (Flex's
/// views, or copies of libtorch's tables).
#[derive(Debug)]
pub(crate) struct Tabs<V> {
    pub cos: Arc<V>,
    pub sin: Arc<V>,
    pub dims: [usize; 3],
}

// By hand: a clone shares the buffers, whatever `V` is.
impl<V> Clone for Tabs<V> {
    fn clone(&self) -> Self {
        Self { cos: self.cos.clone(), sin: self.sin.clone(), dims: self.dims }
    }
}

impl<V: Deref<Target = [f32]>> Tabs<V> {
    fn row(&self, bi: usize, hi: usize, li: usize, hd: usize) -> (&[f32], &[f32]) {
        let [bt, ht, lt] = self.dims;
        let r = (((bi % bt) * ht + hi % ht) * lt + li % lt) * hd;
        (&self.cos[r..r + hd], &self.sin[r..r + hd])
    }
}

fn rotate(n: &[f32], c: &[f32], s: &[f32], o: &mut [f32]) {
    let q = n.len() / 4;
    for half in [0, 2 * q] {
        for j in half..half + q {
            o[j] = n[j] * c[j] - n[j + q] * s[j];
            o[j + q] = n[j + q] * c[j + q] + n[j] * s[j + q];
        }
    }
}

fn rotate_t(g: &[f32], c: &[f32], s: &[f32], dn: &mut [f32]) {
    let q = g.len() / 4;
    for half in [0, 2 * q] {
        for j in half..half + q {
            dn[j] = g[j] * c[j] + g[j + q] * s[j + q];
            dn[j + q] = g[j + q] * c[j + q] - g[j] * s[j];
        }
    }
}

/// Whether cos and sin tables of these shapes broadcast over `z`'s `[B, H, L, hd]` as the
/// written-out multiply would: the same shape, each leading size 1 or `z`'s.
pub(crate) fn tables_fit(cos: [usize; 4], sin: [usize; 4], z: Heads) -> bool {
    let [bt, ht, lt, d] = cos;
    cos == sin && d == z.hd && [(bt, z.b), (ht, z.h), (lt, z.l)].iter().all(|&(a, n)| a == 1 || a == n)
}

/// Whether `len` elements hold `z`'s `B·L` tokens of `H·hd` at a token stride of `ys` (`H·hd`
/// for a contiguous `[B, L, H·hd]`; more for a q or k slice read inside the qkv projection).
fn fits(len: usize, z: Heads, ys: usize) -> bool {
    let (tokens, c) = (z.b * z.l, z.h * z.hd);
    ys >= c && (tokens == 0 || len >= (tokens - 1) * ys + c)
}

/// Forward: the output `[B, H, L, hd]` and `(μ, ρ)` per `(b, h, l)`, from `y`'s tokens `ys`
/// elements apart.
pub(crate) fn ln_rope2d<V: Deref<Target = [f32]> + Sync + Send>(
    y: &[f32],
    gamma: &[f32],
    beta: &[f32],
    t: Option<&Tabs<V>>,
    z: Heads,
    eps: f32,
    ys: usize,
) -> [Vec<f32>; 2] {
    let Heads { b, l, h, hd } = z;
    assert!(
        fits(y.len(), z, ys) && gamma.len() == hd && beta.len() == hd && hd.is_multiple_of(4),
        "ln_rope2d: {z:?}, token stride {ys}, {} elements",
        y.len()
    );
    let (mut out, mut stats) = (vec![0f32; b * l * h * hd], vec![0f32; 2 * b * h * l]);
    par_groups(b * h, &mut [(&mut out, l * hd), (&mut stats, 2 * l)], |bhs, o| {
        let [out, st] = o else { unreachable!() };
        let mut n = vec![0f32; hd];
        for (k, bh) in bhs.enumerate() {
            let (bi, hi) = (bh / h, bh % h);
            for li in 0..l {
                let row = &y[(bi * l + li) * ys + hi * hd..][..hd];
                let mu = sum2(row, row, |a, _| a) / hd as f32;
                let var = sum2(row, row, |a, _| (a - mu) * (a - mu)) / hd as f32;
                let rho = 1.0 / (var + eps).sqrt();
                st[2 * (k * l + li)] = mu;
                st[2 * (k * l + li) + 1] = rho;
                for j in 0..hd {
                    n[j] = (row[j] - mu) * rho * gamma[j] + beta[j];
                }
                let dst = &mut out[(k * l + li) * hd..][..hd];
                match t {
                    Some(t) => {
                        let (c, s) = t.row(bi, hi, li, hd);
                        rotate(&n, c, s, dst);
                    }
                    None => dst.copy_from_slice(&n),
                }
            }
        }
    });
    [out, stats]
}

/// Backward: `[dy` `[B, L, H·hd]` (contiguous), `dγ, dβ]` from `dout` `[B, H, L, hd]`.
pub(crate) fn ln_rope2d_grad<V: Deref<Target = [f32]> + Sync + Send>(
    y: &[f32],
    gamma: &[f32],
    t: Option<&Tabs<V>>,
    stats: &[f32],
    dout: &[f32],
    z: Heads,
    ys: usize,
) -> [Vec<f32>; 3] {
    let Heads { b, l, h, hd } = z;
    let n = b * l * h * hd;
    assert!(fits(y.len(), z, ys) && dout.len() == n && stats.len() == 2 * b * h * l, "ln_rope2d grads: {z:?}");
    let mut dy = vec![0f32; n];
    let dyp = SendPtr(dy.as_mut_ptr());
    // One task (run inline by `par_groups`) when the rows are few.
    let threads = if dout.len() < INLINE_FLOATS { 1 } else { threads_for(b * h) };
    let per = (b * h).div_ceil(threads);
    // One (dγ, dβ) row pair per thread, summed after.
    let mut dgb = vec![0f32; threads * 2 * hd];
    par_slots(threads, &mut [(&mut dgb, 2 * hd)], |slots, o| {
        let acc = &mut o[0];
        let dyp = &dyp;
        let (mut dn, mut xh) = (vec![0f32; hd], vec![0f32; hd]);
        for bh in slots.start * per..(slots.end * per).min(b * h) {
            let (bi, hi) = (bh / h, bh % h);
            for li in 0..l {
                let g = &dout[(bh * l + li) * hd..][..hd];
                match t {
                    Some(t) => {
                        let (c, s) = t.row(bi, hi, li, hd);
                        rotate_t(g, c, s, &mut dn);
                    }
                    None => dn.copy_from_slice(g),
                }
                let off = ((bi * l + li) * h + hi) * hd;
                let row = &y[(bi * l + li) * ys + hi * hd..][..hd];
                let (mu, rho) = (stats[2 * (bh * l + li)], stats[2 * (bh * l + li) + 1]);
                for j in 0..hd {
                    xh[j] = (row[j] - mu) * rho;
                    acc[j] += dn[j] * xh[j];
                    acc[hd + j] += dn[j];
                    dn[j] *= gamma[j];
                }
                let m1 = sum2(&dn, &dn, |a, _| a) / hd as f32;
                let m2 = sum2(&dn, &xh, |a, x| a * x) / hd as f32;
                for j in 0..hd {
                    // SAFETY: each (b, l, h) row of dy is written by the one thread owning (b, h).
                    unsafe { *dyp.0.add(off + j) = rho * (dn[j] - m1 - xh[j] * m2) };
                }
            }
        }
    });
    let (mut dg, mut db) = (vec![0f32; hd], vec![0f32; hd]);
    for r in dgb.chunks(2 * hd) {
        for j in 0..hd {
            dg[j] += r[j];
            db[j] += r[hd + j];
        }
    }
    [dy, dg, db]
}
