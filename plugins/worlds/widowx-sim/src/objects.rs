//! The objects of the Bridge scenes: their parts, real dimensions and colours.
//!
//! An object is a rigid body made of parts; each part is a primitive placed in
//! the object's frame. The object's frame origin is the centre of its bounding
//! box, so an object resting on the table has its origin `half_height` above
//! the table top. One part is the *functional part*: the part a grasp should
//! take (the spoon's handle, the carrot's body, ...), used for OFG labels.

use glam::{DQuat, DVec3};

use crate::mesh::{Primitive, TriMesh};

/// What an object is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ObjectKind {
    Spoon,
    Carrot,
    GreenCube,
    YellowCube,
    Eggplant,
    Towel,
    Plate,
    YellowBasket,
    /// A distractor in the dataset scenes (index into [`DISTRACTORS`]).
    Distractor(usize),
}

/// One part of an object.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    pub name: &'static str,
    pub primitive: Primitive,
    /// Pose of the part in the object frame.
    pub offset: DVec3,
    pub rotation: DQuat,
    /// Linear RGB albedo in [0,1].
    pub color: [f32; 3],
}

/// A task object or distractor.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectModel {
    pub kind: ObjectKind,
    /// Name as a task field would say it ("the spoon", "the yellow basket").
    pub description: String,
    pub parts: Vec<Part>,
    /// Index into `parts` of the part a grasp should take.
    pub functional_part: usize,
    /// kg / m^3.
    pub density: f64,
}

fn part(name: &'static str, primitive: Primitive, offset: DVec3, color: [f32; 3]) -> Part {
    Part {
        name,
        primitive,
        offset,
        rotation: DQuat::IDENTITY,
        color,
    }
}

fn cube(color: [f32; 3], description: &str, kind: ObjectKind) -> ObjectModel {
    // SimplerEnv's Bridge cubes are 3 cm.
    ObjectModel {
        kind,
        description: description.to_string(),
        parts: vec![part(
            "cube",
            Primitive::Box {
                half: DVec3::splat(0.015),
            },
            DVec3::ZERO,
            color,
        )],
        functional_part: 0,
        density: 500.0,
    }
}

/// Spoon (a plastic one, as on the Bridge table): 9 cm handle (1.4 cm wide,
/// 1 cm thick) along -x, 5 x 3.5 cm bowl at +x.
/// The object's frame is centred on the whole spoon's bounding box.
fn spoon() -> ObjectModel {
    let (handle_len, bowl_len) = (0.09, 0.05);
    let total = handle_len + bowl_len;
    let bowl_half_height = 0.007;
    let handle_half_height = 0.005;
    ObjectModel {
        kind: ObjectKind::Spoon,
        description: "the spoon".into(),
        parts: vec![
            part(
                "handle",
                Primitive::Box {
                    half: DVec3::new(handle_len / 2.0, 0.007, handle_half_height),
                },
                DVec3::new(
                    -total / 2.0 + handle_len / 2.0,
                    0.0,
                    -bowl_half_height + handle_half_height,
                ),
                [0.72, 0.73, 0.76],
            ),
            part(
                "bowl",
                Primitive::Ellipsoid {
                    radii: DVec3::new(bowl_len / 2.0, 0.0175, bowl_half_height),
                },
                DVec3::new(total / 2.0 - bowl_len / 2.0, 0.0, 0.0),
                [0.80, 0.81, 0.84],
            ),
        ],
        functional_part: 0,
        density: 1000.0,
    }
}

/// Carrot: 10 cm tapered body (3 cm thick at the top, 8 mm at the tip) with a
/// leafy top along -x.
fn carrot() -> ObjectModel {
    let r = 0.015;
    ObjectModel {
        kind: ObjectKind::Carrot,
        description: "the carrot".into(),
        parts: vec![
            part(
                "body",
                Primitive::Taper {
                    half_length: 0.05,
                    radius_start: r,
                    radius_end: 0.004,
                },
                DVec3::new(0.01, 0.0, 0.0),
                [0.93, 0.42, 0.08],
            ),
            part(
                "leaves",
                Primitive::Ellipsoid {
                    radii: DVec3::new(0.01, 0.009, 0.009),
                },
                DVec3::new(-0.05, 0.0, 0.0),
                [0.20, 0.55, 0.15],
            ),
        ],
        functional_part: 0,
        density: 600.0,
    }
}

/// Eggplant: a 10 x 4.8 x 4.8 cm ellipsoid body with a green calyx at -x.
fn eggplant() -> ObjectModel {
    ObjectModel {
        kind: ObjectKind::Eggplant,
        description: "the eggplant".into(),
        parts: vec![
            part(
                "body",
                Primitive::Ellipsoid {
                    radii: DVec3::new(0.045, 0.024, 0.024),
                },
                DVec3::new(0.006, 0.0, 0.0),
                [0.30, 0.10, 0.38],
            ),
            part(
                "calyx",
                Primitive::Cylinder {
                    radius: 0.01,
                    half_height: 0.008,
                },
                DVec3::new(-0.044, 0.0, 0.0),
                [0.25, 0.45, 0.15],
            ),
        ],
        functional_part: 0,
        density: 400.0,
    }
    .with_part_rotation(1, DQuat::from_rotation_y(std::f64::consts::FRAC_PI_2))
}

/// Towel: 14 x 14 cm cloth, 4 mm thick.
fn towel() -> ObjectModel {
    ObjectModel {
        kind: ObjectKind::Towel,
        description: "the towel".into(),
        parts: vec![part(
            "cloth",
            Primitive::Box {
                half: DVec3::new(0.07, 0.07, 0.002),
            },
            DVec3::ZERO,
            [0.20, 0.42, 0.75],
        )],
        functional_part: 0,
        density: 300.0,
    }
}

/// Plate: 16 cm across, 1 cm high.
fn plate() -> ObjectModel {
    ObjectModel {
        kind: ObjectKind::Plate,
        description: "the plate".into(),
        parts: vec![part(
            "plate",
            Primitive::Cylinder {
                radius: 0.08,
                half_height: 0.005,
            },
            DVec3::ZERO,
            [0.92, 0.92, 0.90],
        )],
        functional_part: 0,
        density: 1500.0,
    }
}

/// Yellow basket: 18 x 18 cm outside, 4 cm high, 6 mm walls and a 4 mm floor.
fn basket() -> ObjectModel {
    let (half_outer, half_height, wall, floor) = (0.09, 0.02, 0.006, 0.004);
    let color = [0.95, 0.80, 0.10];
    let wall_part =
        |name, half: DVec3, offset: DVec3| part(name, Primitive::Box { half }, offset, color);
    let wall_half_height = half_height - floor / 2.0;
    let wall_z = floor / 2.0;
    ObjectModel {
        kind: ObjectKind::YellowBasket,
        description: "the yellow basket".into(),
        parts: vec![
            wall_part(
                "floor",
                DVec3::new(half_outer, half_outer, floor / 2.0),
                DVec3::new(0.0, 0.0, -half_height + floor / 2.0),
            ),
            wall_part(
                "wall_px",
                DVec3::new(wall / 2.0, half_outer, wall_half_height),
                DVec3::new(half_outer - wall / 2.0, 0.0, wall_z),
            ),
            wall_part(
                "wall_nx",
                DVec3::new(wall / 2.0, half_outer, wall_half_height),
                DVec3::new(-half_outer + wall / 2.0, 0.0, wall_z),
            ),
            wall_part(
                "wall_py",
                DVec3::new(half_outer - wall, wall / 2.0, wall_half_height),
                DVec3::new(0.0, half_outer - wall / 2.0, wall_z),
            ),
            wall_part(
                "wall_ny",
                DVec3::new(half_outer - wall, wall / 2.0, wall_half_height),
                DVec3::new(0.0, -half_outer + wall / 2.0, wall_z),
            ),
        ],
        functional_part: 0,
        density: 300.0,
    }
}

/// Distractors for the dataset scenes: shapes and colours the tasks do not use.
pub const DISTRACTORS: [(&str, Primitive, [f32; 3]); 6] = [
    (
        "the red ball",
        Primitive::Ellipsoid {
            radii: DVec3::new(0.022, 0.022, 0.022),
        },
        [0.80, 0.10, 0.10],
    ),
    (
        "the blue cup",
        Primitive::Cylinder {
            radius: 0.03,
            half_height: 0.04,
        },
        [0.10, 0.25, 0.85],
    ),
    (
        "the orange box",
        Primitive::Box {
            half: DVec3::new(0.035, 0.025, 0.02),
        },
        [0.95, 0.55, 0.15],
    ),
    (
        "the white bottle",
        Primitive::Cylinder {
            radius: 0.02,
            half_height: 0.06,
        },
        [0.93, 0.93, 0.95],
    ),
    (
        "the pink sponge",
        Primitive::Box {
            half: DVec3::new(0.04, 0.025, 0.012),
        },
        [0.95, 0.55, 0.70],
    ),
    (
        "the brown potato",
        Primitive::Ellipsoid {
            radii: DVec3::new(0.035, 0.025, 0.02),
        },
        [0.55, 0.38, 0.20],
    ),
];

impl ObjectModel {
    /// The model of a kind of object.
    pub fn of(kind: ObjectKind) -> ObjectModel {
        match kind {
            ObjectKind::Spoon => spoon(),
            ObjectKind::Carrot => carrot(),
            ObjectKind::GreenCube => cube([0.15, 0.65, 0.20], "the green block", kind),
            ObjectKind::YellowCube => cube([0.95, 0.85, 0.10], "the yellow block", kind),
            ObjectKind::Eggplant => eggplant(),
            ObjectKind::Towel => towel(),
            ObjectKind::Plate => plate(),
            ObjectKind::YellowBasket => basket(),
            ObjectKind::Distractor(i) => {
                let (description, primitive, color) = DISTRACTORS[i % DISTRACTORS.len()];
                ObjectModel {
                    kind,
                    description: description.to_string(),
                    parts: vec![part("body", primitive, DVec3::ZERO, color)],
                    functional_part: 0,
                    density: 400.0,
                }
            }
        }
    }

    fn with_part_rotation(mut self, index: usize, rotation: DQuat) -> Self {
        self.parts[index].rotation = rotation;
        self
    }

    /// Mesh of each part in the object frame.
    pub fn part_meshes(&self) -> Vec<TriMesh> {
        self.parts
            .iter()
            .map(|p| p.primitive.mesh().transformed(p.rotation, p.offset))
            .collect()
    }

    /// Half extents of the object's bounding box in its own frame (what the
    /// success checks call the half-length bbox).
    pub fn half_extents(&self) -> DVec3 {
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for mesh in self.part_meshes() {
            let (c, h) = mesh.aabb();
            lo = lo.min(c - h);
            hi = hi.max(c + h);
        }
        (hi - lo) * 0.5
    }

    /// Centre and half extents of one part's bounding box in the object frame.
    pub fn part_box(&self, index: usize) -> (DVec3, DVec3) {
        self.parts[index]
            .primitive
            .mesh()
            .transformed(self.parts[index].rotation, self.parts[index].offset)
            .aabb()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every object's frame is the centre of its bounding box, as the success
    /// checks assume.
    #[test]
    fn objects_are_centred_on_their_bounding_box() {
        let kinds = [
            ObjectKind::Spoon,
            ObjectKind::Carrot,
            ObjectKind::GreenCube,
            ObjectKind::YellowCube,
            ObjectKind::Eggplant,
            ObjectKind::Towel,
            ObjectKind::Plate,
            ObjectKind::YellowBasket,
        ];
        for kind in kinds {
            let model = ObjectModel::of(kind);
            let mut lo = DVec3::splat(f64::INFINITY);
            let mut hi = DVec3::splat(f64::NEG_INFINITY);
            for m in model.part_meshes() {
                for v in m.vertices {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
            let centre = (lo + hi) * 0.5;
            assert!(centre.z.abs() < 1e-9, "{kind:?} z centre {centre}");
        }
    }

    #[test]
    fn cubes_are_three_centimetres() {
        let h = ObjectModel::of(ObjectKind::GreenCube).half_extents();
        assert!((h - DVec3::splat(0.015)).length() < 1e-12);
    }
}
