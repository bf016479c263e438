//! Parity of the editing conditions with every `cond_maps_*` fixture (the authors'
//! `prepare_ray_map` and `normalize_depth_list_global`), through `edit::conditions`. Sizes come
//! from the fixture. Tolerances: rays 1e-5 (f32 unit vectors / metres), normalised depth 1e-5.
//! (`cond_resized`, the latent-size resizing, belongs to video generation.)

use data::geom::{Intrinsics, pose_from_rt};
use r2e2r_tests::{fixture_dirs, read_tensor, rel_max_err};

#[test]
fn ray_maps_and_global_depth_normalisation_match_the_reference() {
    for dir in fixture_dirs("cond_maps_") {
        let (inp, out) = (dir.join("inputs.safetensors"), dir.join("outputs.safetensors"));
        let (_, hw) = read_tensor(&inp, "H_W");
        let (h, w) = (hw[0] as usize, hw[1] as usize);
        let (ks, k) = read_tensor(&inp, "K");
        let (_, c2w) = read_tensor(&inp, "c2w");
        let n = ks[0];
        let (os_shape, want_o) = read_tensor(&out, "rays_o");
        let (ds_shape, want_d) = read_tensor(&out, "rays_d");
        assert_eq!(os_shape, vec![n, h, w, 3]);
        let (mut got_o, mut got_d) = (vec![], vec![]);
        for b in 0..n {
            let kk = &k[9 * b..9 * b + 9];
            let intr = Intrinsics {
                fx: kk[0] as f64,
                fy: kk[4] as f64,
                ppx: kk[2] as f64,
                ppy: kk[5] as f64,
                width: w as u32,
                height: h as u32,
            };
            let m = &c2w[16 * b..16 * b + 16];
            let r = |i: usize, j: usize| m[4 * i + j] as f64;
            let pose = pose_from_rt(
                [[r(0, 0), r(0, 1), r(0, 2)], [r(1, 0), r(1, 1), r(1, 2)], [r(2, 0), r(2, 1), r(2, 2)]],
                [r(0, 3), r(1, 3), r(2, 3)],
            );
            let (o, d) = edit::conditions::ray_map(&intr, &pose);
            got_o.extend(o.into_iter().flatten());
            got_d.extend(d.into_iter().flatten());
        }
        let eo = rel_max_err("rays_o", &os_shape, &got_o, &os_shape, &want_o);
        let ed = rel_max_err("rays_d", &ds_shape, &got_d, &ds_shape, &want_d);
        assert!(eo < 1e-5 && ed < 1e-5, "{}: rays_o {eo:.2e} rays_d {ed:.2e}", dir.display());
        let (s, depth) = read_tensor(&out, "depth_in");
        let (s2, want) = read_tensor(&out, "depth_norm");
        let mut got = depth.clone();
        edit::conditions::normalize_global(&mut got);
        let e = rel_max_err("depth_norm", &s, &got, &s2, &want);
        assert!(e < 1e-5, "{}: depth_norm {e:.2e}", dir.display());
        let (si, cin) = read_tensor(&out, "cond_in");
        let (so, want) = read_tensor(&out, "cond_resized");
        // Future frames go to T_lat = T_f/4 + 1 latent frames: n_mem + (T − n_mem)/4 + 1 = T_out.
        let n_mem =
            (0..si[3]).find(|m| m + (si[3] - m) / 4 + 1 == so[3]).expect("a memory-frame count fits the shapes");
        let (got, gs) = edit::conditions::resize_conditions(
            &cin,
            [si[0], si[1], si[2], si[3], si[4], si[5]],
            n_mem,
            so[3] - n_mem,
            so[4],
            so[5],
        );
        let e = rel_max_err("cond_resized", &gs, &got, &so, &want);
        assert!(e < 1e-5, "{}: cond_resized {e:.2e} (memory frames {n_mem})", dir.display());
    }
}
