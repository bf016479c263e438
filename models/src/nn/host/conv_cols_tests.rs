//! `conv_cols` against the written-out convolution.

use super::conv_cols::*;

/// Deterministic test values in about ±1.4.
pub(super) fn vals(len: usize, seed: usize) -> Vec<f32> {
    (0..len).map(|i| (((i * 7919 + seed * 104729) % 2003) as f32 - 1001.0) / 700.0).collect()
}

/// The convolution written out, and its gradients for `dy` (`Σ dy·y` differentiated by hand).
fn reference(x: &[f32], wt: &[f32], b: &[f32], dy: &[f32], g: Geo) -> [Vec<f32>; 4] {
    let (h, w, k) = (g.h as isize, g.w as isize, g.k);
    let p = (k / 2) as isize;
    let (mut y, mut dx, mut dw) = (vec![0f32; dy.len()], vec![0f32; x.len()], vec![0f32; wt.len()]);
    let mut db = vec![0f32; g.cout];
    for i in 0..g.n {
        for o in 0..g.cout {
            for yy in 0..h {
                for xx in 0..w {
                    let oi = ((i * g.cout + o) as isize * h + yy) * w + xx;
                    let (mut s, d) = (b[o], dy[oi as usize]);
                    db[o] += d;
                    for c in 0..g.cin {
                        for ky in 0..k {
                            for kx in 0..k {
                                let (ys, xs) = (yy + ky as isize - p, xx + kx as isize - p);
                                if ys < 0 || ys >= h || xs < 0 || xs >= w {
                                    continue;
                                }
                                let xi = (((i * g.cin + c) as isize * h + ys) * w + xs) as usize;
                                let wi = ((o * g.cin + c) * k + ky) * k + kx;
                                s += wt[wi] * x[xi];
                                dx[xi] += wt[wi] * d;
                                dw[wi] += x[xi] * d;
                            }
                        }
                    }
                    y[oi as usize] = s;
                }
            }
        }
    }
    [y, dx, dw, db]
}

fn close(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(1f32, |m, v| m.max(v.abs()));
    let err = got.iter().zip(want).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(err <= 2e-5 * scale, "{what}: max error {err} (scale {scale})");
}

/// 3×3 and 1×1, one band and many (a 300-wide image of 16 planes takes one row per band, and
/// its 4 M multiply-adds run on the pool; the others inline; a 1×1 image is all padding),
/// against the written-out convolution and its gradients; the outputs start as NaN, so a
/// cell left unwritten fails.
#[test]
fn forward_and_gradients_equal_the_written_out_convolution() {
    let geos = [
        Geo { n: 2, cin: 3, cout: 5, h: 6, w: 7, k: 3 },
        Geo { n: 1, cin: 16, cout: 12, h: 8, w: 300, k: 3 },
        Geo { n: 2, cin: 6, cout: 3, h: 4, w: 9, k: 1 },
        Geo { n: 1, cin: 3, cout: 2, h: 1, w: 1, k: 3 },
        // The direct AVX-512 kernels: 16- and 8-channel tiles, rows not a multiple of 16.
        Geo { n: 2, cin: 8, cout: 24, h: 5, w: 37, k: 3 },
        Geo { n: 1, cin: 16, cout: 8, h: 3, w: 20, k: 3 },
    ];
    let mut negatives = 0;
    assert!(geos.iter().any(|g| g.n * g.h * g.w * g.cin * g.cout * g.k * g.k >= INLINE_MACS));
    for (gi, g) in geos.into_iter().enumerate() {
        let hw = g.h * g.w;
        let x = vals(g.n * g.cin * hw, 1);
        let wt = vals(g.cout * g.cin * g.k * g.k, 2);
        let b = vals(g.cout, 3);
        let dy = vals(g.n * g.cout * hw, 4);
        let [y_ref, dx_ref, dw_ref, db_ref] = reference(&x, &wt, &b, &dy, g);
        let mut y = vec![f32::NAN; y_ref.len()];
        forward(&x, &wt, Some(&b), g, false, &mut y);
        close(&y, &y_ref, &format!("geo {gi}: y"));
        forward(&x, &wt, Some(&b), g, true, &mut y);
        let relu_ref: Vec<f32> = y_ref.iter().map(|v| v.max(0.0)).collect();
        negatives += y_ref.iter().filter(|&&v| v < 0.0).count();
        close(&y, &relu_ref, &format!("geo {gi}: relu(y)"));
        let mut dx = vec![f32::NAN; x.len()];
        input_grad(&wt, &dy, g, &mut dx);
        let (dw, db) = weight_grad(&x, &dy, g);
        close(&dx, &dx_ref, &format!("geo {gi}: dx"));
        close(&dw, &dw_ref, &format!("geo {gi}: dw"));
        close(&db, &db_ref, &format!("geo {gi}: db"));
    }
    assert!(negatives > 100, "the ReLU had outputs to clear ({negatives})");
}

/// The weight gradient of a pooled convolution is the same bit for bit on 1, 2 and 3 workers.
#[test]
fn the_weight_gradient_does_not_depend_on_the_worker_count() {
    let g = Geo { n: 2, cin: 8, cout: 16, h: 40, w: 60, k: 3 };
    assert!(g.n * g.h * g.w * g.cin * g.cout * 9 >= INLINE_MACS);
    let (x, dy) = (vals(g.n * g.cin * g.h * g.w, 5), vals(g.n * g.cout * g.h * g.w, 6));
    let on = |t: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build().expect("a pool");
        pool.install(|| weight_grad(&x, &dy, g))
    };
    let one = on(1);
    assert_eq!(one, on(2));
    assert_eq!(one, on(3));
}
