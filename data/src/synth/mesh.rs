//! Triangle meshes of primitive shapes, with a material and an instance id per triangle.

use crate::geom::Pose;
use nalgebra::{Point3, Vector3};

/// How a surface is coloured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Texture {
    Plain,
    /// Procedural wood-like stripes in world x/y with the given period (m).
    Wood {
        period: f64,
    },
    /// Checker in world x/y with the given cell size (m) and second colour.
    Checker {
        cell: f64,
        other: [f32; 3],
    },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Linear RGB albedo in [0, 1].
    pub albedo: [f32; 3],
    pub texture: Texture,
    /// Specular/glossy: sensor depth drops out here in the `real` flavour.
    pub specular: bool,
}

impl Material {
    pub fn plain(albedo: [f32; 3]) -> Self {
        Material { albedo, texture: Texture::Plain, specular: false }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct Triangle {
    pub v: [Point3<f64>; 3],
    pub material: Material,
    pub instance: u16,
}

/// Append the triangles of `local` (triangles in a local frame) transformed by `pose`.
pub fn place(out: &mut Vec<Triangle>, local: &[[Point3<f64>; 3]], pose: &Pose, material: Material, instance: u16) {
    for t in local {
        out.push(Triangle { v: [pose * t[0], pose * t[1], pose * t[2]], material, instance });
    }
}

/// Axis-aligned box centred at the origin, outward-facing (counter-clockwise seen from outside).
pub fn cuboid(size: [f64; 3]) -> Vec<[Point3<f64>; 3]> {
    let h = Vector3::new(size[0] / 2.0, size[1] / 2.0, size[2] / 2.0);
    let c = |x: f64, y: f64, z: f64| Point3::new(x * h.x, y * h.y, z * h.z);
    let quads = [
        [c(1., -1., -1.), c(1., 1., -1.), c(1., 1., 1.), c(1., -1., 1.)],
        [c(-1., 1., -1.), c(-1., -1., -1.), c(-1., -1., 1.), c(-1., 1., 1.)],
        [c(1., 1., -1.), c(-1., 1., -1.), c(-1., 1., 1.), c(1., 1., 1.)],
        [c(-1., -1., -1.), c(1., -1., -1.), c(1., -1., 1.), c(-1., -1., 1.)],
        [c(-1., -1., 1.), c(1., -1., 1.), c(1., 1., 1.), c(-1., 1., 1.)],
        [c(-1., 1., -1.), c(1., 1., -1.), c(1., -1., -1.), c(-1., -1., -1.)],
    ];
    quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect()
}

/// Cylinder along z centred at the origin; `caps` = (bottom, top).
pub fn cylinder(radius: f64, length: f64, segments: usize, caps: (bool, bool)) -> Vec<[Point3<f64>; 3]> {
    let mut out = vec![];
    let h = length / 2.0;
    let p = |k: usize, z: f64| {
        let a = std::f64::consts::TAU * k as f64 / segments as f64;
        Point3::new(radius * a.cos(), radius * a.sin(), z)
    };
    for k in 0..segments {
        let (a0, a1, b0, b1) = (p(k, -h), p(k + 1, -h), p(k, h), p(k + 1, h));
        out.push([a0, a1, b1]);
        out.push([a0, b1, b0]);
        if caps.0 {
            out.push([Point3::new(0.0, 0.0, -h), a1, a0]);
        }
        if caps.1 {
            out.push([Point3::new(0.0, 0.0, h), b0, b1]);
        }
    }
    out
}

/// A tube swept along a half circle of radius `r_big` in the x–z plane (x ≥ 0): a mug handle.
pub fn half_torus(r_big: f64, r_small: f64, seg_big: usize, seg_small: usize) -> Vec<[Point3<f64>; 3]> {
    let pt = |i: usize, j: usize| {
        let u = std::f64::consts::PI * (i as f64 / seg_big as f64) - std::f64::consts::FRAC_PI_2;
        let v = std::f64::consts::TAU * j as f64 / seg_small as f64;
        let centre = Vector3::new(r_big * u.cos(), 0.0, r_big * u.sin());
        let radial = Vector3::new(u.cos(), 0.0, u.sin());
        let q = centre + radial * (r_small * v.cos()) + Vector3::y() * (r_small * v.sin());
        Point3::from(q)
    };
    let mut out = vec![];
    for i in 0..seg_big {
        for j in 0..seg_small {
            let (a, b, c, d) = (pt(i, j), pt(i + 1, j), pt(i + 1, j + 1), pt(i, j + 1));
            out.push([a, b, c]);
            out.push([a, c, d]);
        }
    }
    out
}

/// UV sphere centred at the origin.
pub fn sphere(radius: f64, seg: usize) -> Vec<[Point3<f64>; 3]> {
    let pt = |i: usize, j: usize| {
        let th = std::f64::consts::PI * i as f64 / seg as f64;
        let ph = std::f64::consts::TAU * j as f64 / (2 * seg) as f64;
        Point3::new(radius * th.sin() * ph.cos(), radius * th.sin() * ph.sin(), radius * th.cos())
    };
    let mut out = vec![];
    for i in 0..seg {
        for j in 0..2 * seg {
            let (a, b, c, d) = (pt(i, j), pt(i + 1, j), pt(i + 1, j + 1), pt(i, j + 1));
            out.push([a, b, c]);
            out.push([a, c, d]);
        }
    }
    out
}

/// An open-top box (basket) of outer size `size` with wall thickness `wall`, bottom at z = 0.
pub fn open_box(size: [f64; 3], wall: f64) -> Vec<[Point3<f64>; 3]> {
    let [sx, sy, sz] = size;
    let parts: [([f64; 3], [f64; 3]); 5] = [
        ([sx, sy, wall], [0.0, 0.0, wall / 2.0]),
        ([wall, sy, sz], [sx / 2.0 - wall / 2.0, 0.0, sz / 2.0]),
        ([wall, sy, sz], [-sx / 2.0 + wall / 2.0, 0.0, sz / 2.0]),
        ([sx, wall, sz], [0.0, sy / 2.0 - wall / 2.0, sz / 2.0]),
        ([sx, wall, sz], [0.0, -sy / 2.0 + wall / 2.0, sz / 2.0]),
    ];
    parts
        .iter()
        .flat_map(|(s, c)| cuboid(*s).into_iter().map(move |t| t.map(|p| p + Vector3::new(c[0], c[1], c[2]))))
        .collect()
}
