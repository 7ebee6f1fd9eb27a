//! The WidowX 250s as solids: one box per link on the real chain, and the two
//! finger pads.
//!
//! Link frames come from `pvla_motion`'s forward kinematics of the wx250s
//! chain (REFERENCE.md section 3); this module only says which solid rides on
//! which frame. The fingers are prismatic along the gripper's y axis: a finger
//! at joint position `d` (0.015..0.037 m, REFERENCE.md) has its pad's inner face
//! at `|y| = d - PAD_FACE_INSET`, so the pads open to a 5.2 cm gap and close to
//! 8 mm.

use glam::{DAffine3, DQuat, DVec3};

use crate::mesh::Primitive;

/// Finger joint range, metres.
pub const FINGER_MIN: f64 = 0.015;
pub const FINGER_MAX: f64 = 0.037;
/// Joint position -> inner-face distance from the gripper's mid plane.
pub const PAD_FACE_INSET: f64 = 0.011;
/// Pad size: 3 cm along the tool axis, 8 mm thick, 2 cm wide (REFERENCE.md
/// section 9's pads).
pub const PAD_HALF: DVec3 = DVec3::new(0.015, 0.004, 0.01);
/// gripper_link -> ee_gripper_link along x; the pads' tips end there.
pub const EE_OFFSET: f64 = 0.093575;

/// Which frame a solid rides on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkRef {
    Base,
    /// Child link of joint `i` (0 = waist .. 5 = wrist_rotate).
    Joint(usize),
}

/// One box of the arm, in its link's frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmSolid {
    pub name: &'static str,
    pub link: LinkRef,
    pub primitive: Primitive,
    pub offset: DVec3,
    pub rotation: DQuat,
    pub color: [f32; 3],
}

const FRAME_COLOR: [f32; 3] = [0.16, 0.16, 0.18];
const ACCENT_COLOR: [f32; 3] = [0.30, 0.30, 0.34];

/// A box spanning the segment `a -> b` with cross-section half size `t`.
fn segment(
    name: &'static str,
    link: LinkRef,
    a: DVec3,
    b: DVec3,
    t: f64,
    color: [f32; 3],
) -> ArmSolid {
    let d = b - a;
    ArmSolid {
        name,
        link,
        primitive: Primitive::Box {
            half: DVec3::new(d.length() / 2.0 + t * 0.5, t, t),
        },
        offset: (a + b) / 2.0,
        rotation: DQuat::from_rotation_arc(DVec3::X, d.normalize()),
        color,
    }
}

/// The link solids (without the fingers).
pub fn link_solids() -> Vec<ArmSolid> {
    use LinkRef::{Base, Joint};
    let boxed = |name, link, half: DVec3, offset: DVec3, color| ArmSolid {
        name,
        link,
        primitive: Primitive::Box { half },
        offset,
        rotation: DQuat::IDENTITY,
        color,
    };
    vec![
        boxed(
            "base",
            Base,
            DVec3::new(0.06, 0.06, 0.034),
            DVec3::new(-0.01, 0.0, 0.034),
            FRAME_COLOR,
        ),
        boxed(
            "shoulder",
            Joint(0),
            DVec3::new(0.035, 0.04, 0.02),
            DVec3::new(0.0, 0.0, 0.02),
            ACCENT_COLOR,
        ),
        segment(
            "upper_arm",
            Joint(1),
            DVec3::ZERO,
            DVec3::new(0.04975, 0.0, 0.25),
            0.022,
            FRAME_COLOR,
        ),
        segment(
            "upper_forearm",
            Joint(2),
            DVec3::ZERO,
            DVec3::new(0.175, 0.0, 0.0),
            0.02,
            FRAME_COLOR,
        ),
        segment(
            "lower_forearm",
            Joint(3),
            DVec3::ZERO,
            DVec3::new(0.075, 0.0, 0.0),
            0.017,
            ACCENT_COLOR,
        ),
        segment(
            "wrist",
            Joint(4),
            DVec3::ZERO,
            DVec3::new(0.065, 0.0, 0.0),
            0.017,
            FRAME_COLOR,
        ),
        boxed(
            "gripper",
            Joint(5),
            DVec3::new(0.022, 0.042, 0.018),
            DVec3::new(0.028, 0.0, 0.0),
            ACCENT_COLOR,
        ),
    ]
}

/// Left (+y) or right (-y) finger.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Finger {
    Left,
    Right,
}

impl Finger {
    pub const BOTH: [Finger; 2] = [Finger::Left, Finger::Right];

    pub fn sign(self) -> f64 {
        match self {
            Finger::Left => 1.0,
            Finger::Right => -1.0,
        }
    }

    pub fn index(self) -> usize {
        match self {
            Finger::Left => 0,
            Finger::Right => 1,
        }
    }
}

/// Pose of a finger's pad centre in the robot frame, from the gripper link
/// frame and the finger's joint position.
pub fn pad_frame(gripper: &DAffine3, finger: Finger, opening: f64) -> DAffine3 {
    let y = finger.sign() * (opening - PAD_FACE_INSET + PAD_HALF.y);
    *gripper * DAffine3::from_translation(DVec3::new(EE_OFFSET - PAD_HALF.x, y, 0.0))
}

/// The finger's bar from the gripper body to the pad, in the pad's frame
/// (drawn, not simulated: the pad is what touches).
pub fn finger_bar() -> (Primitive, DVec3) {
    (
        Primitive::Box {
            half: DVec3::new(0.008, 0.003, 0.008),
        },
        DVec3::new(-PAD_HALF.x - 0.008, 0.0, 0.0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pad_faces_span_the_documented_gap() {
        let g = DAffine3::IDENTITY;
        let face = |f: Finger, d: f64| pad_frame(&g, f, d).translation.y - f.sign() * PAD_HALF.y;
        assert!((face(Finger::Left, FINGER_MAX) - 0.026).abs() < 1e-12);
        assert!((face(Finger::Right, FINGER_MAX) + 0.026).abs() < 1e-12);
        assert!((face(Finger::Left, FINGER_MIN) - 0.004).abs() < 1e-12);
        // Pad tips end at the end-effector point.
        let tip = pad_frame(&g, Finger::Left, 0.03).translation.x + PAD_HALF.x;
        assert!((tip - EE_OFFSET).abs() < 1e-12);
    }
}
