//! The DPT heads' full-resolution tail `conv1x1(relu(conv3x3(x)))` (upstream `output_conv2`:
//! `Conv2d(features/2, 32, 3, padding 1)`, ReLU, `Conv2d(32, output_dim, 1)`), forward and
//! backward one band of rows at a time on the direct kernels (`conv3x3_avx512`). Backend-free;
//! the tch backends run it as one node (`nn::tch::conv_tail`).
//!
//! As three nodes, the backward made six passes over 32-channel tensors at full resolution
//! (14 MB each on the tiny recon step's 3 × 168×224): the 1×1's input gradient written and its
//! weight gradient reading the hidden activation, the ReLU mask reading both and writing the
//! masked gradient, and the 3×3's two gradients reading that back. Here each band of [`ROWS`]
//! rows computes the masked gradient `dh` of its rows and one row either side into the thread's
//! scratch (in L2), then from it the 3×3's input-gradient rows and weight gradient and the 1×1's
//! weight gradient: the hidden activation is read once and `dh` never reaches memory. The
//! forward applies the 1×1 to each band of the hidden activation while it is in cache.

use super::conv_cols::{Geo, bands};
use super::conv3x3_avx512::{self as direct, Planes, store_mask};
use super::pool::SendPtr;
use std::arch::x86_64::*;

/// `n` images of `cin` planes `h`×`w` → `mid` channels (3×3, padding 1, ReLU) → `cout` (1×1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Tail {
    pub n: usize,
    pub cin: usize,
    pub mid: usize,
    pub cout: usize,
    pub h: usize,
    pub w: usize,
}

/// Output rows per band.
const ROWS: usize = 8;
/// The most 1×1 outputs (the DPT heads have 2 or 4): accumulators kept in registers, 1, 2, 4
/// or 8 of them (the weights past `cout` are zero).
const MAX_OUT: usize = 8;

impl Tail {
    /// Whether these kernels take it: AVX-512F, channel counts in eights, at most [`MAX_OUT`]
    /// outputs.
    pub(crate) fn runs(&self) -> bool {
        let eights = self.cin.is_multiple_of(8) && self.mid.is_multiple_of(8);
        eights && (1..=MAX_OUT).contains(&self.cout) && self.n * self.h * self.w > 0 && direct::available()
    }
    fn conv(&self) -> Geo {
        Geo { n: self.n, cin: self.cin, cout: self.mid, h: self.h, w: self.w, k: 3 }
    }
    fn dims(&self) -> (usize, usize, usize) {
        (self.mid, self.cout, self.w)
    }
}

/// `w2` `[cout][mid]` as `[mid][MAX_OUT]`, zero past `cout`.
fn pad_out(w2: &[f32], t: Tail) -> Vec<f32> {
    let mut p = vec![0f32; t.mid * MAX_OUT];
    for k in 0..t.cout {
        for c in 0..t.mid {
            p[c * MAX_OUT + k] = w2[k * t.mid + c];
        }
    }
    p
}

/// The forward: `hid = relu(conv3x3(x; w3, b3))` `[n, mid, h, w]` (the backward's input) and
/// `out = conv1x1(hid; w2, b2)` `[n, cout, h, w]`, both overwritten.
pub(crate) fn forward(
    x: &[f32],
    (w3, b3): (&[f32], &[f32]),
    (w2, b2): (&[f32], &[f32]),
    t: Tail,
    hid: &mut [f32],
    out: &mut [f32],
) {
    let hw = t.h * t.w;
    assert!(t.runs(), "conv tail kernels for {t:?}");
    assert!(x.len() == t.n * t.cin * hw && hid.len() == t.n * t.mid * hw && out.len() == t.n * t.cout * hw);
    assert!(w3.len() == t.mid * t.cin * 9 && b3.len() == t.mid && w2.len() == t.cout * t.mid && b2.len() == t.cout);
    let (kp, w2p) = (direct::pack(w3, t.mid, t.cin, false), pad_out(w2, t));
    let (hp, op) = (SendPtr(hid.as_mut_ptr()), SendPtr(out.as_mut_ptr()));
    let (hp, op) = (&hp, &op);
    bands(&t.conv(), ROWS, (0, 0), |_, _, i, y0, r| {
        let hi = hp.0.wrapping_add(i * t.mid * hw);
        // SAFETY: AVX-512F checked (`runs`); image i's planes, rows y0..y0+r of `hid` and `out`
        // written by this job only, then read back by it.
        unsafe {
            let xi = x.as_ptr().add(i * t.cin * hw);
            direct::conv_rows((xi, hw), &kp, Some(b3), (t.cin, t.mid, t.h, t.w), (y0, r), true, (hi, hw));
            let (hi, out) = ((hi, hw), (op.0.add(i * t.cout * hw), hw));
            match t.cout {
                1 => mix_rows::<1>(hi, &w2p, b2, t.dims(), (y0, r), out),
                2 => mix_rows::<2>(hi, &w2p, b2, t.dims(), (y0, r), out),
                3 | 4 => mix_rows::<4>(hi, &w2p, b2, t.dims(), (y0, r), out),
                _ => mix_rows::<MAX_OUT>(hi, &w2p, b2, t.dims(), (y0, r), out),
            }
        }
    });
}

/// The gradients `[dw3, db3, dw2, db2]` for the output gradient `g` `[n, cout, h, w]`, and
/// `dx` (overwritten) when asked; `hid` is the forward's.
pub(crate) fn backward(
    x: &[f32],
    hid: &[f32],
    (w3, w2): (&[f32], &[f32]),
    g: &[f32],
    t: Tail,
    dx: Option<&mut [f32]>,
) -> [Vec<f32>; 4] {
    let hw = t.h * t.w;
    assert!(t.runs(), "conv tail kernels for {t:?}");
    assert!(x.len() == t.n * t.cin * hw && hid.len() == t.n * t.mid * hw && g.len() == t.n * t.cout * hw);
    assert!(
        w3.len() == t.mid * t.cin * 9 && w2.len() == t.cout * t.mid && dx.as_ref().is_none_or(|d| d.len() == x.len())
    );
    let (kf, w2p) = (direct::pack(w3, t.mid, t.cin, true), pad_out(w2, t));
    let (n3, n2) = (t.mid * t.cin * 9, t.cout * t.mid);
    let dp = dx.map(|d| SendPtr(d.as_mut_ptr()));
    let dp = &dp;
    let scratch = t.mid * (ROWS + 2) * t.w;
    let parts = bands(&t.conv(), ROWS, (scratch, n3 + t.mid + n2 + t.cout), |dh, acc, i, y0, r| {
        // The scratch holds dh for rows s0..s1; every position below is in its coordinates.
        let (s0, s1) = (y0.saturating_sub(1), (y0 + r + 1).min(t.h));
        let (rows, ds, band) = (s1 - s0, (s1 - s0) * t.w, (y0 - s0, r));
        let (dw3, rest) = acc.split_at_mut(n3);
        let (db3, rest) = rest.split_at_mut(t.mid);
        let (dw2, db2) = rest.split_at_mut(n2);
        let at = |p: &[f32], c: usize| p[(i * c * hw + s0 * t.w)..].as_ptr();
        let (hi, gi, xi) = ((at(hid, t.mid), hw), (at(g, t.cout), hw), (at(x, t.cin), hw));
        // SAFETY: AVX-512F checked; the planes' rows s0..s1 of image i lie inside the buffers
        // checked above; `dh` is this thread's scratch of `mid` planes of `rows` rows; this job
        // alone writes dx's rows y0..y0+r of image i; the accumulators are this slot's.
        unsafe {
            let out = (dh.as_mut_ptr(), ds);
            match t.cout {
                1 => masked_grad_rows::<1>(hi, gi, &w2p, t.dims(), rows, out),
                2 => masked_grad_rows::<2>(hi, gi, &w2p, t.dims(), rows, out),
                3 | 4 => masked_grad_rows::<4>(hi, gi, &w2p, t.dims(), rows, out),
                _ => masked_grad_rows::<MAX_OUT>(hi, gi, &w2p, t.dims(), rows, out),
            }
            let dh = (dh.as_ptr(), ds);
            if let Some(dp) = dp {
                let dst = (dp.0.add(i * t.cin * hw + s0 * t.w), hw);
                direct::conv_rows(dh, &kf, None, (t.mid, t.cin, rows, t.w), band, false, dst);
            }
            direct::weight_grad_rows(xi, dh, (t.cin, t.mid, rows, t.w), band, dw3);
            band_sums((hi, gi, dh), t.dims(), band, (dw2, db2, db3));
        }
    });
    let mut sums = vec![0f32; n3 + t.mid + n2 + t.cout];
    for p in parts.chunks(sums.len()) {
        sums.iter_mut().zip(p).for_each(|(a, b)| *a += b);
    }
    let (dw3, rest) = sums.split_at(n3);
    let (db3, rest) = rest.split_at(t.mid);
    let (dw2, db2) = rest.split_at(n2);
    [dw3.to_vec(), db3.to_vec(), dw2.to_vec(), db2.to_vec()]
}

/// `out[k] = b2[k] + Σ_c w2p[c][k] · h[c]` on rows `y0..y0+r`.
///
/// # Safety
/// AVX-512F; `h` holds `mid` planes and `out` `cout` planes whose rows `y0..y0+r` (`w` floats)
/// this call alone writes.
#[target_feature(enable = "avx512f")]
unsafe fn mix_rows<const C: usize>(
    (h, hs): Planes<*mut f32>,
    w2p: &[f32],
    b2: &[f32],
    (mid, cout, w): (usize, usize, usize),
    (y0, r): (usize, usize),
    (out, os): Planes<*mut f32>,
) {
    for yy in y0..y0 + r {
        for x0 in (0..w).step_by(16) {
            let (st, at) = (store_mask(x0, w), yy * w + x0);
            let mut acc: [__m512; C] = std::array::from_fn(|k| _mm512_set1_ps(b2.get(k).copied().unwrap_or(0.0)));
            for c in 0..mid {
                // SAFETY: lanes past the row are masked off.
                let v = unsafe { _mm512_maskz_loadu_ps(st, h.wrapping_add(c * hs + at)) };
                for (a, &wk) in acc.iter_mut().zip(&w2p[c * MAX_OUT..][..C]) {
                    *a = _mm512_fmadd_ps(_mm512_set1_ps(wk), v, *a);
                }
            }
            for (k, &a) in acc.iter().enumerate().take(cout) {
                // SAFETY: as the caller promises.
                unsafe { _mm512_mask_storeu_ps(out.add(k * os + at), st, a) };
            }
        }
    }
}

/// `dh[c] = Σ_k w2p[c][k] · g[k]` where `h[c] > 0`, else 0, on rows `0..rows` (the ReLU's
/// mask on the 1×1's input gradient).
///
/// # Safety
/// AVX-512F; `h` holds `mid` planes and `g` `cout` planes of at least `rows` rows, `dh` `mid`.
#[target_feature(enable = "avx512f")]
unsafe fn masked_grad_rows<const C: usize>(
    (h, hs): Planes<*const f32>,
    (g, gs): Planes<*const f32>,
    w2p: &[f32],
    (mid, cout, w): (usize, usize, usize),
    rows: usize,
    (dh, ds): Planes<*mut f32>,
) {
    let zero = _mm512_setzero_ps();
    for yy in 0..rows {
        for x0 in (0..w).step_by(16) {
            let (st, at) = (store_mask(x0, w), yy * w + x0);
            // SAFETY (all loads and stores): lanes past the row are masked off.
            let gv: [__m512; C] = std::array::from_fn(|k| {
                if k < cout { unsafe { _mm512_maskz_loadu_ps(st, g.add(k * gs + at)) } } else { zero }
            });
            for c in 0..mid {
                let mut v = zero;
                for (&gk, &wk) in gv.iter().zip(&w2p[c * MAX_OUT..][..C]) {
                    v = _mm512_fmadd_ps(_mm512_set1_ps(wk), gk, v);
                }
                let hv = unsafe { _mm512_maskz_loadu_ps(st, h.add(c * hs + at)) };
                let on = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(hv, zero);
                unsafe { _mm512_mask_storeu_ps(dh.add(c * ds + at), st, _mm512_maskz_mov_ps(on, v)) };
            }
        }
    }
}

/// Over rows `y0..y0+r`: `dw2[k][c] += Σ g[k]·h[c]`, `db2[k] += Σ g[k]`, `db3[c] += Σ dh[c]`.
///
/// # Safety
/// AVX-512F; the planes hold those rows.
#[target_feature(enable = "avx512f")]
unsafe fn band_sums(
    (h, g, dh): (Planes<*const f32>, Planes<*const f32>, Planes<*const f32>),
    (mid, cout, w): (usize, usize, usize),
    (y0, r): (usize, usize),
    (dw2, db2, db3): (&mut [f32], &mut [f32], &mut [f32]),
) {
    let zero = _mm512_setzero_ps();
    // SAFETY (every load): lanes past the row are masked off; rows inside the planes.
    let load = |(p, s): Planes<*const f32>, c: usize, at: usize, st: u16| unsafe {
        _mm512_maskz_loadu_ps(st, p.add(c * s + at))
    };
    for c in 0..mid {
        let (mut acc, mut d) = ([zero; MAX_OUT], zero);
        for yy in y0..y0 + r {
            for x0 in (0..w).step_by(16) {
                let (st, at) = (store_mask(x0, w), yy * w + x0);
                let hv = load(h, c, at, st);
                d = _mm512_add_ps(d, load(dh, c, at, st));
                for (k, a) in acc.iter_mut().enumerate().take(cout) {
                    *a = _mm512_fmadd_ps(load(g, k, at, st), hv, *a);
                }
            }
        }
        db3[c] += _mm512_reduce_add_ps(d);
        for (k, a) in acc.iter().enumerate().take(cout) {
            dw2[k * mid + c] += _mm512_reduce_add_ps(*a);
        }
    }
    for (k, s) in db2.iter_mut().enumerate() {
        let mut a = zero;
        for yy in y0..y0 + r {
            for x0 in (0..w).step_by(16) {
                let (st, at) = (store_mask(x0, w), yy * w + x0);
                a = _mm512_add_ps(a, load(g, k, at, st));
            }
        }
        *s += _mm512_reduce_add_ps(a);
    }
}

#[cfg(test)]
mod tests {
    use super::super::conv_cols;
    use super::super::conv_cols_tests::vals;
    use super::*;

    /// The tail as separate convolutions (`conv_cols`, tested against the written-out
    /// convolution): `[out, hid, dx, dw3, db3, dw2, db2]`.
    fn separate(x: &[f32], w: [&[f32]; 4], g: &[f32], t: Tail) -> [Vec<f32>; 7] {
        let hw = t.h * t.w;
        let g3 = t.conv();
        let g1 = Geo { cin: t.mid, cout: t.cout, k: 1, ..g3 };
        let (mut hid, mut out) = (vec![0f32; t.n * t.mid * hw], vec![0f32; t.n * t.cout * hw]);
        conv_cols::forward(x, w[0], Some(w[1]), g3, true, &mut hid);
        conv_cols::forward(&hid, w[2], Some(w[3]), g1, false, &mut out);
        let mut dh = vec![0f32; hid.len()];
        conv_cols::input_grad(w[2], g, g1, &mut dh);
        dh.iter_mut().zip(&hid).for_each(|(d, &h)| *d = if h > 0.0 { *d } else { 0.0 });
        let (dw2, db2) = conv_cols::weight_grad(&hid, g, g1);
        let mut dx = vec![0f32; x.len()];
        conv_cols::input_grad(w[0], &dh, g3, &mut dx);
        let (dw3, db3) = conv_cols::weight_grad(x, &dh, g3);
        [out, hid, dx, dw3, db3, dw2, db2]
    }

    fn close(a: &[f32], b: &[f32], what: &str, t: Tail) {
        assert_eq!(a.len(), b.len(), "{what} of {t:?}");
        let scale = b.iter().fold(1f32, |m, v| m.max(v.abs()));
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= 1e-5 * scale, "{what} of {t:?} at {i}: {x} against {y}");
        }
    }

    /// Values and every gradient equal the separate convolutions': one band and several (the
    /// halo rows), widths that are not multiples of 16, 1, 2, 3, 4 and 8 outputs, inline and on
    /// the pool.
    #[test]
    fn the_fused_tail_equals_the_separate_convolutions() {
        let tails = [
            Tail { n: 1, cin: 8, mid: 8, cout: 1, h: 1, w: 5 },
            Tail { n: 2, cin: 8, mid: 16, cout: 2, h: 19, w: 21 },
            Tail { n: 1, cin: 16, mid: 8, cout: 8, h: 9, w: 16 },
            Tail { n: 1, cin: 8, mid: 8, cout: 3, h: 10, w: 17 },
            Tail { n: 2, cin: 8, mid: 32, cout: 4, h: 40, w: 37 },
        ];
        if !direct::available() {
            // Without AVX-512F the kernels decline and the callers run the separate ops.
            assert!(tails.iter().all(|t| !t.runs()), "tail kernels without AVX-512F");
            return;
        }
        for t in tails {
            let hw = t.h * t.w;
            let x = vals(t.n * t.cin * hw, 1);
            let (w3, b3) = (vals(t.mid * t.cin * 9, 2), vals(t.mid, 3));
            let (w2, b2) = (vals(t.cout * t.mid, 4), vals(t.cout, 5));
            let g = vals(t.n * t.cout * hw, 6);
            let want = separate(&x, [&w3, &b3, &w2, &b2], &g, t);
            let (mut hid, mut out) = (vec![f32::NAN; want[1].len()], vec![f32::NAN; want[0].len()]);
            forward(&x, (&w3, &b3), (&w2, &b2), t, &mut hid, &mut out);
            close(&out, &want[0], "output", t);
            close(&hid, &want[1], "hidden activation", t);
            let mut dx = vec![f32::NAN; x.len()];
            let got = backward(&x, &hid, (&w3, &w2), &g, t, Some(&mut dx));
            close(&dx, &want[2], "dx", t);
            for (k, what) in ["dw3", "db3", "dw2", "db2"].iter().enumerate() {
                close(&got[k], &want[3 + k], what, t);
            }
            assert_eq!(backward(&x, &hid, (&w3, &w2), &g, t, None), got, "without dx");
        }
    }
}
