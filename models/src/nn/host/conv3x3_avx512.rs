//! Direct 3×3 (padding 1, stride 1) convolutions of channels-first f32 planes with AVX-512F, for
//! `conv_cols`' few-channel convolutions: no patch matrix. The im2col route copies every input
//! row nine times into the patch matrix and the GEMM then packs that matrix again; on the DPT
//! heads' full-resolution 8→32 convolution (3 × 168×224) those copies were a third of the time.
//!
//! - `conv_rows`: output rows `y0..y0+r` of one image. A register tile is 16 (or 8) output
//!   channels × 16 pixels of a row; per input channel and tap, one (masked) load of 16 shifted
//!   input pixels feeds 16 (8) FMAs with broadcast weights. The input gradient is this
//!   convolution of the output gradient with the flipped, transposed kernel. (8 channels × 32
//!   pixels, two loads per tap, ran the DPT heads' 32→8 input gradient at 3 × 168×224 2–3×
//!   slower than 8 × 16 on Zen 5: alone 9.6–10.2 against 2.4–4.5 ms on 2 threads, inside the
//!   tiny recon step 10.0 against 3.6 ms; 8 × 48 was slower still.)
//! - `weight_grad_rows`: `dw[o][c][t] += Σ dy[o][p] · x_t[c][p]` over rows `y0..y0+r`, a tile
//!   of 8 output channels × the 3 taps of one kernel row of one input channel (24 accumulators),
//!   summed across lanes at the end of the rows.
//!
//! Borders: lanes outside the row are masked off in the loads (AVX-512 masked loads do not
//! touch masked-off elements); rows outside the image are skipped.

use std::arch::x86_64::*;

/// Whether this CPU has AVX-512F (std caches the answer).
pub(crate) fn available() -> bool {
    is_x86_feature_detected!("avx512f")
}

/// `w` `[cout][cin][3][3]` as `[cin·9][cout]` (the forward's kernel), or with `flip` the input
/// gradient's: `[cout·9][cin]`, tap `t` holding `w[o][c][8 − t]`.
pub(crate) fn pack(w: &[f32], cout: usize, cin: usize, flip: bool) -> Vec<f32> {
    let mut p = vec![0f32; w.len()];
    for o in 0..cout {
        for c in 0..cin {
            for t in 0..9 {
                let v = w[(o * cin + c) * 9 + t];
                match flip {
                    false => p[(c * 9 + t) * cout + o] = v,
                    true => p[(o * 9 + 8 - t) * cin + c] = v,
                }
            }
        }
    }
    p
}

/// The lanes of a 16-pixel vector at `x0` inside a row of `w` pixels.
pub(crate) fn store_mask(x0: usize, w: usize) -> u16 {
    match w.saturating_sub(x0) {
        n if n >= 16 => u16::MAX,
        n => (1u16 << n) - 1,
    }
}

/// Lane masks of a 16-pixel vector at `x0` for the three horizontal taps (input columns
/// `x0 + kx − 1 + lane` inside `0..w`), and the store mask (`x0 + lane < w`).
fn masks(x0: usize, w: usize) -> ([u16; 3], u16) {
    let m = |lo: isize| {
        (0..16).fold(0u16, |m, l| {
            let x = x0 as isize + lo + l as isize;
            if x >= 0 && x < w as isize { m | 1 << l } else { m }
        })
    };
    ([m(-1), m(0), m(1)], m(0))
}

/// Planes of `h` rows × `w` floats: `(row 0 of plane 0, floats from one plane to the next)`.
/// A whole tensor's are `h·w` apart; a band's scratch holds fewer rows per plane.
pub(crate) type Planes<P> = (P, usize);

/// Output rows `y0..y0+r` of one image: `y[o]` (overwritten) `= b[o] + Σ_c,t kp[(c·9+t)·cout
/// + o] · x[c]` shifted by tap `t` (rows outside `0..h` are zero), then `max(·, 0)` with
/// `relu`. `cout` must be a multiple of 8.
///
/// # Safety
/// AVX-512F is available; `x` holds `cin` planes of `h`×`w`, `y` `cout` planes whose rows
/// `y0..y0+r` (`w` floats each) this call alone writes, `kp` `cin·9·cout` floats.
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn conv_rows(
    x: Planes<*const f32>,
    kp: &[f32],
    bias: Option<&[f32]>,
    (cin, cout, h, w): (usize, usize, usize, usize),
    (y0, r): (usize, usize),
    relu: bool,
    y: Planes<*mut f32>,
) {
    debug_assert!(cout.is_multiple_of(8) && kp.len() == cin * 9 * cout && x.1 >= h * w);
    for yy in y0..y0 + r {
        let mut o = 0;
        while o < cout {
            // SAFETY: as the caller promises; each tile reads inside `x` and `kp`.
            unsafe {
                if cout - o >= 16 {
                    tile::<16>(x, kp, bias, (cin, cout, h, w), yy, o, relu, y);
                    o += 16;
                } else {
                    tile::<8>(x, kp, bias, (cin, cout, h, w), yy, o, relu, y);
                    o += 8;
                }
            }
        }
    }
}

/// One output row `yy` of channels `o0..o0+OB`, 16 pixels at a time.
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn tile<const OB: usize>(
    (x, xs): Planes<*const f32>,
    kp: &[f32],
    bias: Option<&[f32]>,
    (cin, cout, h, w): (usize, usize, usize, usize),
    yy: usize,
    o0: usize,
    relu: bool,
    (y, ys): Planes<*mut f32>,
) {
    let mut x0 = 0;
    while x0 < w {
        let (m, st) = masks(x0, w);
        let mut acc = [_mm512_setzero_ps(); OB];
        if let Some(b) = bias {
            for (j, a) in acc.iter_mut().enumerate() {
                *a = _mm512_set1_ps(b[o0 + j]);
            }
        }
        for c in 0..cin {
            for ky in 0..3 {
                let Some(row) = (yy + ky).checked_sub(1).filter(|&v| v < h) else { continue };
                let row = x.wrapping_add(c * xs + row * w);
                for kx in 0..3 {
                    // SAFETY: lanes outside the row are masked off (not accessed).
                    let v = unsafe { _mm512_maskz_loadu_ps(m[kx], row.wrapping_add(x0 + kx).wrapping_sub(1)) };
                    let wk = &kp[((c * 9 + ky * 3 + kx) * cout + o0)..][..OB];
                    for (a, &wv) in acc.iter_mut().zip(wk) {
                        *a = _mm512_fmadd_ps(_mm512_set1_ps(wv), v, *a);
                    }
                }
            }
        }
        for (j, &a) in acc.iter().enumerate() {
            let v = if relu { _mm512_max_ps(a, _mm512_setzero_ps()) } else { a };
            // SAFETY: the store mask keeps the lanes inside the row of plane o0 + j.
            unsafe { _mm512_mask_storeu_ps(y.add((o0 + j) * ys + yy * w + x0), st, v) };
        }
        x0 += 16;
    }
}

/// Adds rows `y0..y0+r` of one image to the weight gradient `dw` `[cout][cin][9]`:
/// `dw[o][c][t] += Σ_p dy[o][p] · x[c][p + shift(t)]` (0 outside rows `0..h`).
///
/// # Safety
/// AVX-512F is available; `x` holds `cin` planes of `h`×`w`, `dy` `cout` planes whose rows
/// `y0..y0+r` are `w` floats each.
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn weight_grad_rows(
    x: Planes<*const f32>,
    dy: Planes<*const f32>,
    (cin, cout, h, w): (usize, usize, usize, usize),
    (y0, r): (usize, usize),
    dw: &mut [f32],
) {
    debug_assert!(x.1 >= h * w && dw.len() == cout * cin * 9);
    let mk: Vec<([u16; 3], u16)> = (0..w).step_by(16).map(|x0| masks(x0, w)).collect();
    let d = (cin, h, w);
    for c in 0..cin {
        for ky in 0..3 {
            let mut o = 0;
            while o < cout {
                // SAFETY: as the caller promises.
                o += unsafe {
                    match cout - o {
                        n if n >= 8 => wtile::<8>(x, dy, d, (y0, r), (c, ky, o), &mk, dw),
                        n if n >= 4 => wtile::<4>(x, dy, d, (y0, r), (c, ky, o), &mk, dw),
                        _ => wtile::<1>(x, dy, d, (y0, r), (c, ky, o), &mk, dw),
                    }
                };
            }
        }
    }
}

/// The three taps of kernel row `ky` of input channel `c` for output channels `o0..o0+OB`
/// (3·OB accumulators); returns `OB`.
#[target_feature(enable = "avx512f")]
unsafe fn wtile<const OB: usize>(
    (x, xs): Planes<*const f32>,
    (dy, ds): Planes<*const f32>,
    (cin, h, w): (usize, usize, usize),
    (y0, r): (usize, usize),
    (c, ky, o0): (usize, usize, usize),
    mk: &[([u16; 3], u16)],
    dw: &mut [f32],
) -> usize {
    let mut acc = [[_mm512_setzero_ps(); 3]; OB];
    for yy in y0..y0 + r {
        let Some(row) = (yy + ky).checked_sub(1).filter(|&v| v < h) else { continue };
        let row = x.wrapping_add(c * xs + row * w);
        for (v, &(m, st)) in mk.iter().enumerate() {
            let x0 = 16 * v;
            // SAFETY: masked-off lanes are not accessed; the rest lie inside the planes.
            let xs: [__m512; 3] = std::array::from_fn(|kx| unsafe {
                _mm512_maskz_loadu_ps(m[kx], row.wrapping_add(x0 + kx).wrapping_sub(1))
            });
            for (i, a) in acc.iter_mut().enumerate() {
                // SAFETY: as above.
                let d = unsafe { _mm512_maskz_loadu_ps(st, dy.wrapping_add((o0 + i) * ds + yy * w + x0)) };
                for kx in 0..3 {
                    a[kx] = _mm512_fmadd_ps(d, xs[kx], a[kx]);
                }
            }
        }
    }
    for (i, a) in acc.iter().enumerate() {
        for (kx, v) in a.iter().enumerate() {
            dw[((o0 + i) * cin + c) * 9 + ky * 3 + kx] += _mm512_reduce_add_ps(*v);
        }
    }
    OB
}
