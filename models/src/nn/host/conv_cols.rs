//! 3×3 (padding 1) and 1×1 stride-1 convolutions of channels-first f32 buffers, forward and
//! backward, as GEMMs over bands of image rows: a band's patch matrix (`cols`, `[Cin·k², R·W]`,
//! "im2col") is built in a scratch buffer that stays in the core's L2, and one GEMM per band
//! writes the band's output rows of every channel. The backward builds the same patches of `x`
//! for the weight gradient and of the output gradient (with the flipped kernel) for the input
//! gradient, so every band writes only its own rows and the bands run on all cores.
//!
//! Backend-free; the tch backends run it on libtorch's buffers (`nn::tch::conv`), where oneDNN's
//! kernels for the DPT heads' few-channel convolutions at full resolution ran at 80–90 GFLOP/s
//! forward and needed format reorders (8→32 channels 3×3 on 3 × 168×224: 5.9 ms forward, 13.3
//! ms backward in PyTorch 2.9 on 2 threads).
//!
//! On CPUs with AVX-512F the 3×3 ones (with 8·k output channels forward, 8·k input channels for
//! the input gradient) run on direct kernels instead (`conv3x3_avx512`: no patch matrix, whose
//! copies and the GEMM's packing of them were a third of the time). Alone, on 2 threads, 8→32
//! channels at 3 × 168×224 went 3.6 → 1.6 ms forward, 5.0 → 2.2 ms input and 5.7 → 2.3 ms weight
//! gradient; inside the tiny recon step, where the operands come from memory, about 3 % of the
//! step at first, then 12 % more once the 8-channel tiles were one vector wide (the input
//! gradient 10.0 → 3.6 ms there). The DPT heads' full-resolution `conv1x1(relu(conv3x3))` runs
//! fused per band of rows (`conv_tail`).

#[cfg(target_arch = "x86_64")]
use super::conv3x3_avx512 as direct;
use super::pool::SendPtr;
use super::rows::par_slots;

/// The convolution's sizes: `n` images of `cin` planes `h`×`w` → `cout` planes, kernel `k`
/// (1, or 3 with padding 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Geo {
    pub n: usize,
    pub cin: usize,
    pub cout: usize,
    pub h: usize,
    pub w: usize,
    pub k: usize,
}

/// Scratch floats per band's patch matrix (256 KiB: a quarter of a Zen 5 core's L2).
const BAND_FLOATS: usize = 1 << 16;

impl Geo {
    /// `(cin, cout, h, w)`, the direct kernels' sizes.
    #[cfg(target_arch = "x86_64")]
    fn dims(&self) -> (usize, usize, usize, usize) {
        (self.cin, self.cout, self.h, self.w)
    }
    fn plane(&self) -> usize {
        self.h * self.w
    }
    /// Rows per band for a patch matrix of `c·k²` rows.
    fn band(&self, c: usize) -> usize {
        (BAND_FLOATS / (c * self.k * self.k * self.w).max(1)).clamp(1, self.h)
    }
    /// The (image, first row) of every band.
    fn jobs(&self, rows: usize) -> Vec<(usize, usize)> {
        (0..self.n).flat_map(|i| (0..self.h).step_by(rows).map(move |y| (i, y))).collect()
    }
}

/// `cols[(c·k + ky)·k + kx][r·w + x] = src[c][y0 + r + ky − p][x + kx − p]` (0 outside), for
/// the `rows` rows from `y0` of one image's `c` planes.
fn im2col(src: &[f32], g: &Geo, c: usize, y0: usize, rows: usize, cols: &mut [f32]) {
    let (h, w, k) = (g.h, g.w, g.k);
    let p = k / 2;
    let len = rows * w;
    for ch in 0..c {
        let plane = &src[ch * h * w..][..h * w];
        for ky in 0..k {
            for kx in 0..k {
                let dst = &mut cols[((ch * k + ky) * k + kx) * len..][..len];
                for r in 0..rows {
                    let d = &mut dst[r * w..][..w];
                    let ys = (y0 + r + ky).checked_sub(p).filter(|&y| y < h);
                    let Some(ys) = ys else {
                        d.fill(0.0);
                        continue;
                    };
                    let s = &plane[ys * w..][..w];
                    // d[x] = s[x + kx − p]
                    match kx as isize - p as isize {
                        0 => d.copy_from_slice(s),
                        -1 => {
                            d[0] = 0.0;
                            d[1..].copy_from_slice(&s[..w - 1]);
                        }
                        _ => {
                            d[..w - 1].copy_from_slice(&s[1..]);
                            d[w - 1] = 0.0;
                        }
                    }
                }
            }
        }
    }
}

/// `dst (m×n) = [dst +] a (m×k) · b (k×n)`, each operand given by its pointer and (row, column)
/// strides, on the calling thread.
///
/// # Safety
/// Every pointer addresses a live f32 buffer holding the elements its strides reach; `dst` is
/// written by this call only.
unsafe fn mm(
    dims: [usize; 3],
    dst: (*mut f32, isize, isize),
    acc: bool,
    a: (*const f32, isize, isize),
    b: (*const f32, isize, isize),
) {
    let [m, n, k] = dims;
    // SAFETY: as the caller promises.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.0,
            dst.2,
            dst.1,
            acc,
            a.0,
            a.2,
            a.1,
            b.0,
            b.2,
            b.1,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// Convolutions of fewer multiply-adds than this run on the calling thread (~10 µs on one core;
/// waking the pool's workers, which also meet libgomp's spinning ones on tch, costs about as
/// much: the tiny VGGT's 16-channel fusion convolutions at 8×8 are ~0.2 M).
pub(crate) const INLINE_MACS: usize = 1 << 21;

/// Bands are split into this many fixed runs (slots) on the pool, whatever its size, each with
/// its own scratch, so the weight gradient's partial sums, added in slot order, are the same
/// bit for bit on any worker count (training runs resume exactly).
const SLOTS: usize = 8;

thread_local! {
    /// Each thread's patch matrix, kept between calls (fully written before each use).
    static COLS: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Runs `job(cols, acc, image, y0, rows)` for every band: in one slot on the calling thread
/// below [`INLINE_MACS`], else in [`SLOTS`] fixed runs of bands spread over the pool
/// (`rows::par_slots`). `cols` is the thread's patch scratch (`cols_len` floats, stale
/// contents), `acc` the slot's accumulator (`acc_len` floats, zeroed at the start); returns the
/// accumulators, slot after slot.
pub(crate) fn bands(
    g: &Geo,
    rows: usize,
    (cols_len, acc_len): (usize, usize),
    job: impl Fn(&mut [f32], &mut [f32], usize, usize, usize) + Sync,
) -> Vec<f32> {
    let jobs = g.jobs(rows);
    let inline = g.n * g.plane() * g.cin * g.cout * g.k * g.k < INLINE_MACS;
    let slots = if inline { 1 } else { jobs.len().clamp(1, SLOTS) };
    let per = jobs.len().div_ceil(slots);
    let mut acc = vec![0f32; slots * acc_len];
    let mut outs = [(&mut acc[..], acc_len)];
    let outs: &mut [(&mut [f32], usize)] = if acc_len == 0 { &mut [] } else { &mut outs };
    par_slots(slots, outs, |range, pieces| {
        COLS.with_borrow_mut(|cols| {
            if cols.len() < cols_len {
                cols.resize(cols_len, 0.0);
            }
            for (k, s) in range.enumerate() {
                let a = pieces.first_mut().map_or(&mut [][..], |p| &mut p[k * acc_len..][..acc_len]);
                for &(i, y0) in jobs.iter().skip(s * per).take(per) {
                    job(&mut cols[..cols_len], a, i, y0, rows.min(g.h - y0));
                }
            }
        });
    });
    acc
}

/// The forward: `y[i][o] = b[o] + Σ w[o][c][ky][kx] · x[i][c][· + ky − p][· + kx − p]`, then
/// `max(y, 0)` with `relu`; `x` `[n, cin, h, w]`, `wt` `[cout, cin, k, k]`, `bias` `[cout]`,
/// `y` `[n, cout, h, w]` (overwritten).
pub(crate) fn forward(x: &[f32], wt: &[f32], bias: Option<&[f32]>, g: Geo, relu: bool, y: &mut [f32]) {
    let (hw, kd) = (g.plane(), g.cin * g.k * g.k);
    assert!(x.len() == g.n * g.cin * hw && wt.len() == g.cout * kd && y.len() == g.n * g.cout * hw, "conv buffers");
    #[cfg(target_arch = "x86_64")]
    if g.k == 3 && g.cout.is_multiple_of(8) && direct::available() {
        direct_conv(&g, x, &direct::pack(wt, g.cout, g.cin, false), bias, relu, y);
        return;
    }
    let rows = g.band(g.cin);
    let yp = SendPtr(y.as_mut_ptr());
    let yp = &yp;
    let cols_len = if g.k == 1 { 0 } else { kd * rows * g.w };
    bands(&g, rows, (cols_len, 0), |cols, _, i, y0, r| {
        let len = r * g.w;
        let xi = &x[i * g.cin * hw..][..g.cin * hw];
        // SAFETY: the band's output cells (image i, rows y0..y0+r of every plane) are written by
        // this job only; the operands are the buffers checked above and this task's scratch.
        unsafe {
            let dst = yp.0.add(i * g.cout * hw + y0 * g.w);
            for o in 0..g.cout {
                let b = bias.map_or(0.0, |b| b[o]);
                std::slice::from_raw_parts_mut(dst.add(o * hw), len).fill(b);
            }
            let b = if g.k == 1 {
                (xi.as_ptr().add(y0 * g.w), hw as isize, 1)
            } else {
                im2col(xi, &g, g.cin, y0, r, cols);
                (cols.as_ptr(), len as isize, 1)
            };
            mm([g.cout, len, kd], (dst, hw as isize, 1), true, (wt.as_ptr(), kd as isize, 1), b);
            if relu {
                for o in 0..g.cout {
                    std::slice::from_raw_parts_mut(dst.add(o * hw), len).iter_mut().for_each(|v| *v = v.max(0.0));
                }
            }
        }
    });
}

/// `direct::conv_rows` over every band of `g`'s images, `src` `[n, cin, h, w]` into `dst`
/// `[n, cout, h, w]` (overwritten), with the kernel `kp` packed by `direct::pack`.
#[cfg(target_arch = "x86_64")]
fn direct_conv(g: &Geo, src: &[f32], kp: &[f32], bias: Option<&[f32]>, relu: bool, dst: &mut [f32]) {
    let hw = g.plane();
    let dp = SendPtr(dst.as_mut_ptr());
    let dp = &dp;
    bands(g, g.band(g.cin), (0, 0), |_, _, i, y0, r| {
        let src = &src[i * g.cin * hw..][..g.cin * hw];
        // SAFETY: the caller checked AVX-512F; image i's planes, rows y0..y0+r written by this
        // job only.
        unsafe {
            direct::conv_rows((src.as_ptr(), hw), kp, bias, g.dims(), (y0, r), relu, (dp.0.add(i * g.cout * hw), hw))
        }
    });
}

/// The input gradient `dx` `[n, cin, h, w]` (overwritten) from `dy` `[n, cout, h, w]`:
/// `conv(dy, flipped wᵀ)`, per band the patches of `dy` (`[cout·k², R·w]`) against the kernel
/// `wf[c][(o·k + ky)·k + kx] = w[o][c][k−1−ky][k−1−kx]`.
pub(crate) fn input_grad(wt: &[f32], dy: &[f32], g: Geo, dx: &mut [f32]) {
    let (hw, kk) = (g.plane(), g.k * g.k);
    assert!(
        dy.len() == g.n * g.cout * hw && dx.len() == g.n * g.cin * hw && wt.len() == g.cout * g.cin * kk,
        "conv gradient buffers"
    );
    #[cfg(target_arch = "x86_64")]
    if g.k == 3 && g.cin.is_multiple_of(8) && direct::available() {
        // The convolution of dy by the flipped, transposed kernel.
        let t = Geo { cin: g.cout, cout: g.cin, ..g };
        direct_conv(&t, dy, &direct::pack(wt, g.cout, g.cin, true), None, false, dx);
        return;
    }
    let kd = g.cout * kk;
    let mut wf = vec![0f32; g.cin * kd];
    for o in 0..g.cout {
        for c in 0..g.cin {
            for t in 0..kk {
                wf[c * kd + o * kk + t] = wt[(o * g.cin + c) * kk + kk - 1 - t];
            }
        }
    }
    let rows = g.band(g.cout);
    let dp = SendPtr(dx.as_mut_ptr());
    let (dp, wf) = (&dp, &wf);
    let cols_len = if g.k == 1 { 0 } else { kd * rows * g.w };
    bands(&g, rows, (cols_len, 0), |cols, _, i, y0, r| {
        let len = r * g.w;
        let di = &dy[i * g.cout * hw..][..g.cout * hw];
        // SAFETY: as in `forward`: this job alone writes rows y0..y0+r of image i's planes.
        unsafe {
            let b = if g.k == 1 {
                (di.as_ptr().add(y0 * g.w), hw as isize, 1)
            } else {
                im2col(di, &g, g.cout, y0, r, cols);
                (cols.as_ptr(), len as isize, 1)
            };
            let dst = dp.0.add(i * g.cin * hw + y0 * g.w);
            mm([g.cin, len, kd], (dst, hw as isize, 1), false, (wf.as_ptr(), kd as isize, 1), b);
        }
    });
}

/// The weight and bias gradients (`[cout, cin, k, k]`, `[cout]`) from `x` and `dy`:
/// `dw[o][j] = Σ dy[o][p] · cols[j][p]` over every band (one accumulator per slot, summed in
/// slot order), and
/// `db[o] = Σ dy[o][p]`.
pub(crate) fn weight_grad(x: &[f32], dy: &[f32], g: Geo) -> (Vec<f32>, Vec<f32>) {
    let (hw, kd) = (g.plane(), g.cin * g.k * g.k);
    assert!(dy.len() == g.n * g.cout * hw && x.len() == g.n * g.cin * hw, "conv gradient buffers");
    let rows = g.band(g.cin);
    let cols_len = if g.k == 1 { 0 } else { kd * rows * g.w };
    #[cfg(target_arch = "x86_64")]
    let on_direct = g.k == 3 && direct::available();
    #[cfg(not(target_arch = "x86_64"))]
    let on_direct = false;
    let cols_len = if on_direct { 0 } else { cols_len };
    // Each slot's accumulator: its dw, then its db.
    let parts = bands(&g, rows, (cols_len, g.cout * kd + g.cout), |cols, acc, i, y0, r| {
        let len = r * g.w;
        let (dw, db) = acc.split_at_mut(g.cout * kd);
        let xi = &x[i * g.cin * hw..][..g.cin * hw];
        let di = &dy[i * g.cout * hw + y0 * g.w..];
        #[cfg(target_arch = "x86_64")]
        if on_direct {
            // SAFETY: AVX-512F checked; image i's planes; dw is this slot's own accumulator.
            let planes = |p: &[f32]| (p.as_ptr(), hw);
            unsafe {
                direct::weight_grad_rows(
                    planes(xi),
                    planes(&dy[i * g.cout * hw..][..g.cout * hw]),
                    g.dims(),
                    (y0, r),
                    dw,
                )
            };
            for (o, s) in db.iter_mut().enumerate() {
                *s += di[o * hw..][..len].iter().sum::<f32>();
            }
            return;
        }
        let b = if g.k == 1 {
            (xi[y0 * g.w..].as_ptr(), 1, hw as isize)
        } else {
            im2col(xi, &g, g.cin, y0, r, cols);
            (cols.as_ptr(), 1, len as isize)
        };
        // SAFETY: dy's band (rows y0..y0+r of each plane, `hw` apart) and the patches lie inside
        // their buffers; dw is this task's own accumulator.
        unsafe { mm([g.cout, kd, len], (dw.as_mut_ptr(), kd as isize, 1), true, (di.as_ptr(), hw as isize, 1), b) };
        for (o, s) in db.iter_mut().enumerate() {
            *s += di[o * hw..][..len].iter().sum::<f32>();
        }
    });
    let (mut dw, mut db) = (vec![0f32; g.cout * kd], vec![0f32; g.cout]);
    for p in parts.chunks(g.cout * kd + g.cout) {
        let (pw, pb) = p.split_at(g.cout * kd);
        dw.iter_mut().zip(pw).for_each(|(a, b)| *a += b);
        db.iter_mut().zip(pb).for_each(|(a, b)| *a += b);
    }
    (dw, db)
}
