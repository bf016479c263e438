//! The randomised tabletop: a textured table, a mug (cylinder + handle), a basket (open box),
//! optionally a cup; poses, colours and lighting drawn from a seeded RNG.

use super::mesh::{Material, Texture, Triangle, cuboid, cylinder, half_torus, open_box, place};
use super::raster::Light;
use crate::geom::Pose;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Instance ids in the ground-truth masks.
pub const ID_BACKGROUND: u16 = 0;
pub const ID_TABLE: u16 = 1;
pub const ID_MUG: u16 = 2;
pub const ID_BASKET: u16 = 3;
pub const ID_CUP: u16 = 4;
/// Robot link k (in `Robot::links` order) has id `ID_ROBOT_BASE + k`.
pub const ID_ROBOT_BASE: u16 = 100;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObjectKind {
    Mug,
    Basket,
    Cup,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Object {
    pub name: String,
    pub kind: ObjectKind,
    pub instance: u16,
    /// Mug/cup: [radius, height, 0]; basket: outer [x, y, z].
    pub dims: [f64; 3],
    pub colour: [f32; 3],
    /// world_from_object at frame 0; the object frame sits at the centre of its base.
    pub pose: Pose,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Table {
    pub centre: [f64; 2],
    pub size: [f64; 2],
    /// Height of the top surface (world z, m).
    pub height: f64,
    pub colour: [f32; 3],
    pub wood_period: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Scene {
    pub table: Table,
    pub objects: Vec<Object>,
    pub light_dir: [f64; 3],
    pub light_intensity: f32,
    pub ambient: f32,
    pub floor_colour: [f32; 3],
    pub wall_colour: [f32; 3],
}

fn colour(rng: &mut impl Rng) -> [f32; 3] {
    [rng.gen_range(0.1..0.95), rng.gen_range(0.1..0.95), rng.gen_range(0.1..0.95)]
}

fn yaw_pose(x: f64, y: f64, z: f64, yaw: f64) -> Pose {
    Pose::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw))
}

/// Where `Scene::sample` puts the mug: the right-arm side of the reachable band.
fn mug_pose(rng: &mut impl Rng, height: f64) -> Pose {
    yaw_pose(rng.gen_range(0.62..0.72), rng.gen_range(-0.24..-0.14), height, rng.gen_range(-0.6..0.6))
}

/// Where `Scene::sample` puts the basket: further left.
fn basket_pose(rng: &mut impl Rng, height: f64) -> Pose {
    yaw_pose(rng.gen_range(0.64..0.72), rng.gen_range(0.02..0.10), height, rng.gen_range(-0.3..0.3))
}

impl Scene {
    /// This scene (table, light, objects' sizes and colours: one fixed workspace) with the mug
    /// and the basket placed anew, uniformly over the ranges `sample` draws them from; other
    /// objects stay.
    pub fn relayout(&self, rng: &mut impl Rng) -> Scene {
        let mut s = self.clone();
        let h = s.table.height;
        for o in &mut s.objects {
            match o.name.as_str() {
                "mug" => o.pose = mug_pose(rng, h),
                "basket" => o.pose = basket_pose(rng, h),
                _ => {}
            }
        }
        s
    }

    /// Draw a scene. The mug goes on the right-arm side, the basket further left, both in the
    /// reachable band in front of the robot.
    pub fn sample(rng: &mut impl Rng, with_cup: bool) -> Scene {
        let height = rng.gen_range(0.66..0.70);
        let table = Table {
            centre: [0.78, 0.0],
            size: [0.7, 1.4],
            height,
            colour: [rng.gen_range(0.45..0.7), rng.gen_range(0.3..0.45), rng.gen_range(0.15..0.3)],
            wood_period: rng.gen_range(0.03..0.08),
        };
        let mug_r = rng.gen_range(0.035..0.045);
        let mug = Object {
            name: "mug".into(),
            kind: ObjectKind::Mug,
            instance: ID_MUG,
            dims: [mug_r, rng.gen_range(0.08..0.11), 0.0],
            colour: colour(rng),
            pose: mug_pose(rng, height),
        };
        let basket = Object {
            name: "basket".into(),
            kind: ObjectKind::Basket,
            instance: ID_BASKET,
            dims: [rng.gen_range(0.16..0.2), rng.gen_range(0.18..0.24), rng.gen_range(0.06..0.09)],
            colour: colour(rng),
            pose: basket_pose(rng, height),
        };
        let mut objects = vec![mug, basket];
        if with_cup {
            objects.push(Object {
                name: "cup".into(),
                kind: ObjectKind::Cup,
                instance: ID_CUP,
                dims: [0.03, 0.08, 0.0],
                colour: colour(rng),
                pose: yaw_pose(rng.gen_range(0.8..0.9), rng.gen_range(0.2..0.3), height, 0.0),
            });
        }
        let ld = Vector3::new(rng.gen_range(-0.4..0.4), rng.gen_range(-0.4..0.4), -1.0).normalize();
        Scene {
            table,
            objects,
            light_dir: [ld.x, ld.y, ld.z],
            light_intensity: rng.gen_range(0.55..0.8),
            ambient: rng.gen_range(0.25..0.4),
            floor_colour: [0.35, 0.36, 0.38],
            wall_colour: [rng.gen_range(0.6..0.85), rng.gen_range(0.6..0.85), rng.gen_range(0.6..0.85)],
        }
    }

    pub fn light(&self) -> Light {
        Light {
            dir: Vector3::from(self.light_dir),
            intensity: self.light_intensity,
            ambient: self.ambient,
            sky: self.wall_colour,
        }
    }

    /// Static triangles: floor, back wall, table (top and legs).
    pub fn static_triangles(&self) -> Vec<Triangle> {
        let mut out = vec![];
        let t = &self.table;
        place(
            &mut out,
            &cuboid([8.0, 8.0, 0.01]),
            &yaw_pose(1.0, 0.0, -0.005, 0.0),
            Material::plain(self.floor_colour),
            ID_BACKGROUND,
        );
        place(
            &mut out,
            &cuboid([0.05, 8.0, 4.0]),
            &yaw_pose(2.6, 0.0, 2.0, 0.0),
            Material::plain(self.wall_colour),
            ID_BACKGROUND,
        );
        let top = Material { albedo: t.colour, texture: Texture::Wood { period: t.wood_period }, specular: false };
        place(
            &mut out,
            &cuboid([t.size[0], t.size[1], 0.03]),
            &yaw_pose(t.centre[0], t.centre[1], t.height - 0.015, 0.0),
            top,
            ID_TABLE,
        );
        for (dx, dy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
            let p = yaw_pose(
                t.centre[0] + dx * (t.size[0] / 2.0 - 0.05),
                t.centre[1] + dy * (t.size[1] / 2.0 - 0.05),
                (t.height - 0.03) / 2.0,
                0.0,
            );
            place(
                &mut out,
                &cuboid([0.04, 0.04, t.height - 0.03]),
                &p,
                Material::plain([t.colour[0] * 0.6, t.colour[1] * 0.6, t.colour[2] * 0.6]),
                ID_TABLE,
            );
        }
        out
    }

    /// Triangles of object `i` at pose `pose`.
    pub fn object_triangles(&self, i: usize, pose: &Pose, out: &mut Vec<Triangle>) {
        let o = &self.objects[i];
        match o.kind {
            ObjectKind::Mug | ObjectKind::Cup => {
                let [r, h, _] = o.dims;
                let m = Material { albedo: o.colour, texture: Texture::Plain, specular: o.kind == ObjectKind::Mug };
                let body = pose * Pose::translation(0.0, 0.0, h / 2.0);
                place(out, &cylinder(r, h, 24, (true, false)), &body, m, o.instance);
                // Inside wall (seen through the open top) and the coffee-dark bottom.
                let inner: Vec<_> =
                    cylinder(r * 0.9, h * 0.95, 24, (false, false)).into_iter().map(|t| [t[0], t[2], t[1]]).collect();
                place(
                    out,
                    &inner,
                    &(pose * Pose::translation(0.0, 0.0, h * 0.525)),
                    Material::plain([o.colour[0] * 0.5, o.colour[1] * 0.5, o.colour[2] * 0.5]),
                    o.instance,
                );
                if o.kind == ObjectKind::Mug {
                    let handle = pose * Pose::translation(r, 0.0, h * 0.55);
                    place(out, &half_torus(h * 0.28, 0.008, 10, 6), &handle, m, o.instance);
                }
            }
            ObjectKind::Basket => {
                let m = Material {
                    albedo: o.colour,
                    texture: Texture::Checker {
                        cell: 0.02,
                        other: [o.colour[0] * 0.7, o.colour[1] * 0.7, o.colour[2] * 0.7],
                    },
                    specular: false,
                };
                place(out, &open_box(o.dims, 0.008), pose, m, o.instance);
            }
        }
    }
}
