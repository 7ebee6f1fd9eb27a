//! Robot models: a serial kinematic chain described as data.
//!
//! A [`RobotDescription`] is the serde form (TOML or JSON) of a chain: joints in
//! order from the base, each with its parent and child link, the fixed origin
//! from the parent link frame (xyz + URDF roll-pitch-yaw), its axis, type,
//! position and velocity limits; the end-effector frame as a fixed offset on a
//! link; and the collision spheres attached to each link. [`RobotModel`] is the
//! validated, ready-to-evaluate form. The WidowX 250s ships as
//! `robots/wx250s.toml` (REFERENCE.md section 3), loaded by [`RobotModel::wx250s`].

use std::collections::HashSet;

use glam::{DAffine3, DMat3, DQuat, DVec3, EulerRot};
use serde::{Deserialize, Serialize};

use crate::MotionError;

/// The WidowX 250s chain, as shipped with this crate.
pub const WX250S_TOML: &str = include_str!("../robots/wx250s.toml");

/// Whether a joint rotates about or slides along its axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JointType {
    Revolute,
    Prismatic,
}

/// One joint of the chain, as written in a robot description file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointDescription {
    pub name: String,
    #[serde(rename = "type")]
    pub joint_type: JointType,
    /// Link the joint hangs from: the base link for the first joint, else the
    /// previous joint's child.
    pub parent: String,
    /// Link the joint moves.
    pub child: String,
    /// Joint origin in the parent link frame, metres.
    pub origin_xyz: [f64; 3],
    /// Joint origin rotation, URDF roll-pitch-yaw (R = Rz(y) Ry(p) Rx(r)), radians.
    #[serde(default)]
    pub origin_rpy: [f64; 3],
    /// Axis in the joint frame; normalised on load.
    pub axis: [f64; 3],
    /// Position limits: radians (revolute) or metres (prismatic).
    pub lower: f64,
    pub upper: f64,
    /// Velocity limit, rad/s or m/s.
    pub velocity: f64,
    /// Effort limit, N m or N (the URDF's `effort`, which cuRobo's loaders
    /// require to be positive; pvla-motion plans kinematically and does not
    /// read it). 0 when the description gives none.
    #[serde(default)]
    pub effort: f64,
}

/// The end-effector frame: a fixed offset from one link's frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EndEffectorDescription {
    pub name: String,
    pub parent: String,
    pub xyz: [f64; 3],
    #[serde(default)]
    pub rpy: [f64; 3],
}

/// A collision sphere fixed to a link (centre in the link frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SphereDescription {
    pub link: String,
    pub center: [f64; 3],
    pub radius: f64,
}

/// A serial chain as data: what a robot file (TOML or JSON) holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotDescription {
    pub name: String,
    pub base_link: String,
    pub joints: Vec<JointDescription>,
    pub end_effector: EndEffectorDescription,
    /// A collision-free configuration with the arm raised, used as a via-point
    /// seed when a direct path is blocked (cuRobo's `retract_config`).
    pub retract: Vec<f64>,
    #[serde(default)]
    pub spheres: Vec<SphereDescription>,
}

/// A validated joint.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    pub joint_type: JointType,
    pub child: String,
    /// Parent link frame -> joint frame at zero position.
    pub origin: DAffine3,
    /// Unit axis in the joint frame.
    pub axis: DVec3,
    pub lower: f64,
    pub upper: f64,
    pub velocity: f64,
}

impl Joint {
    /// The joint's motion at position `q`: joint frame -> child link frame.
    pub fn motion(&self, q: f64) -> DAffine3 {
        match self.joint_type {
            JointType::Revolute => DAffine3::from_mat3(DMat3::from_axis_angle(self.axis, q)),
            JointType::Prismatic => DAffine3::from_translation(self.axis * q),
        }
    }
}

/// A collision sphere attached to the child link of joint `joint` (or to the
/// base, `joint == None`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkSphere {
    /// Index of the joint whose child link carries the sphere; `None` for the base.
    pub joint: Option<usize>,
    pub center: DVec3,
    pub radius: f64,
}

/// A validated serial chain, ready for kinematics and planning.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    pub name: String,
    pub base_link: String,
    pub joints: Vec<Joint>,
    pub end_effector_name: String,
    /// Index of the joint whose child link carries the end effector.
    pub end_effector_joint: usize,
    /// That link's frame -> end-effector frame.
    pub end_effector_offset: DAffine3,
    pub retract: Vec<f64>,
    pub spheres: Vec<LinkSphere>,
}

impl RobotModel {
    /// A configuration drawn uniformly within every joint's limits.
    pub fn random_configuration(&self, rng: &mut impl rand::Rng) -> Vec<f64> {
        self.joints
            .iter()
            .map(|j| rng.random_range(j.lower..=j.upper))
            .collect()
    }

    /// The WidowX 250s (wx250s) arm, from the shipped `robots/wx250s.toml`.
    pub fn wx250s() -> RobotModel {
        // The shipped file is checked by this crate's tests; failing here would
        // mean the crate itself was built broken.
        RobotModel::from_toml_str(WX250S_TOML, "robots/wx250s.toml")
            .expect("the shipped wx250s description is valid")
    }

    /// Parses and validates a TOML robot description. `source_name` (a path)
    /// is used in error messages.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<RobotModel, MotionError> {
        let description: RobotDescription =
            toml::from_str(text).map_err(|e| MotionError::Parse {
                source_name: source_name.to_string(),
                message: e.to_string(),
            })?;
        RobotModel::from_description(&description)
    }

    /// Parses and validates a JSON robot description.
    pub fn from_json_str(text: &str, source_name: &str) -> Result<RobotModel, MotionError> {
        let description: RobotDescription =
            serde_json::from_str(text).map_err(|e| MotionError::Parse {
                source_name: source_name.to_string(),
                message: e.to_string(),
            })?;
        RobotModel::from_description(&description)
    }

    /// Validates a description: finite numbers, non-zero axes, ordered
    /// limits, positive velocities, every parent link known and the links
    /// forming one chain from the base.
    pub fn from_description(d: &RobotDescription) -> Result<RobotModel, MotionError> {
        if d.joints.is_empty() {
            return Err(MotionError::NoJoints);
        }
        let mut names = HashSet::new();
        let mut links = vec![d.base_link.clone()];
        let mut joints = Vec::with_capacity(d.joints.len());
        for jd in &d.joints {
            let finite = |field: &'static str, values: &[f64]| -> Result<(), MotionError> {
                match values.iter().find(|v| !v.is_finite()) {
                    Some(&value) => Err(MotionError::NonFinite {
                        joint: jd.name.clone(),
                        field,
                        value,
                    }),
                    None => Ok(()),
                }
            };
            finite("origin_xyz", &jd.origin_xyz)?;
            finite("origin_rpy", &jd.origin_rpy)?;
            finite("axis", &jd.axis)?;
            finite("lower", &[jd.lower])?;
            finite("upper", &[jd.upper])?;
            finite("velocity", &[jd.velocity])?;
            if !names.insert(jd.name.clone()) {
                return Err(MotionError::DuplicateJoint {
                    joint: jd.name.clone(),
                });
            }
            let expected = links.last().expect("links starts with the base");
            if &jd.parent != expected {
                return Err(MotionError::UnknownParent {
                    joint: jd.name.clone(),
                    parent: jd.parent.clone(),
                    expected: expected.clone(),
                });
            }
            if links.contains(&jd.child) {
                return Err(MotionError::DuplicateLink {
                    link: jd.child.clone(),
                });
            }
            let axis = DVec3::from_array(jd.axis);
            if axis.length() < 1e-9 {
                return Err(MotionError::ZeroAxis {
                    joint: jd.name.clone(),
                    axis: jd.axis,
                });
            }
            if jd.lower > jd.upper {
                return Err(MotionError::InvalidLimits {
                    joint: jd.name.clone(),
                    lower: jd.lower,
                    upper: jd.upper,
                });
            }
            if jd.velocity <= 0.0 {
                return Err(MotionError::InvalidVelocity {
                    joint: jd.name.clone(),
                    velocity: jd.velocity,
                });
            }
            links.push(jd.child.clone());
            joints.push(Joint {
                name: jd.name.clone(),
                joint_type: jd.joint_type,
                child: jd.child.clone(),
                origin: frame(jd.origin_xyz, jd.origin_rpy),
                axis: axis.normalize(),
                lower: jd.lower,
                upper: jd.upper,
                velocity: jd.velocity,
            });
        }

        let ee = &d.end_effector;
        let ee_owner = format!("end effector `{}`", ee.name);
        check_finite(&ee_owner, "xyz", &ee.xyz)?;
        check_finite(&ee_owner, "rpy", &ee.rpy)?;
        let end_effector_joint = link_joint(&links, &ee.parent, &ee_owner)?.ok_or_else(|| {
            MotionError::InvalidEntry {
                owner: ee_owner.clone(),
                message: "must hang from a moving link, not the base".to_string(),
            }
        })?;

        if d.retract.len() != joints.len() {
            return Err(MotionError::InvalidEntry {
                owner: "retract".to_string(),
                message: format!(
                    "has {} values, the chain has {} joints",
                    d.retract.len(),
                    joints.len()
                ),
            });
        }
        for (value, joint) in d.retract.iter().zip(&joints) {
            if !value.is_finite() || *value < joint.lower || *value > joint.upper {
                return Err(MotionError::InvalidEntry {
                    owner: "retract".to_string(),
                    message: format!(
                        "value {value} for joint `{}` is outside [{}, {}]",
                        joint.name, joint.lower, joint.upper
                    ),
                });
            }
        }

        let mut spheres = Vec::with_capacity(d.spheres.len());
        for (i, s) in d.spheres.iter().enumerate() {
            let owner = format!("sphere {i} on link `{}`", s.link);
            check_finite(&owner, "center", &s.center)?;
            check_finite(&owner, "radius", &[s.radius])?;
            if s.radius <= 0.0 {
                return Err(MotionError::InvalidEntry {
                    owner,
                    message: format!("radius {} must be positive", s.radius),
                });
            }
            spheres.push(LinkSphere {
                joint: link_joint(&links, &s.link, &owner)?,
                center: DVec3::from_array(s.center),
                radius: s.radius,
            });
        }

        Ok(RobotModel {
            name: d.name.clone(),
            base_link: d.base_link.clone(),
            joints,
            end_effector_name: ee.name.clone(),
            end_effector_joint,
            end_effector_offset: frame(ee.xyz, ee.rpy),
            retract: d.retract.clone(),
            spheres,
        })
    }

    /// Number of joints (degrees of freedom).
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    pub fn joint_names(&self) -> Vec<String> {
        self.joints.iter().map(|j| j.name.clone()).collect()
    }

    pub fn lower_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.lower).collect()
    }

    pub fn upper_limits(&self) -> Vec<f64> {
        self.joints.iter().map(|j| j.upper).collect()
    }

    /// Checks a joint vector's length and finiteness (the one check every
    /// entry point makes before evaluating anything).
    pub fn check_joints(&self, q: &[f64], what: &str) -> Result<(), MotionError> {
        if q.len() != self.dof() {
            return Err(MotionError::DimensionMismatch {
                robot: self.name.clone(),
                expected: self.dof(),
                got: q.len(),
            });
        }
        if q.iter().any(|v| !v.is_finite()) {
            return Err(MotionError::NonFiniteInput {
                what: what.to_string(),
                value: q.to_vec(),
            });
        }
        Ok(())
    }

    /// The first joint (in chain order) whose value lies outside its limits
    /// by more than `tolerance`.
    pub fn limit_violation(&self, q: &[f64], tolerance: f64) -> Option<usize> {
        self.joints
            .iter()
            .zip(q)
            .position(|(j, &v)| v < j.lower - tolerance || v > j.upper + tolerance)
    }

    /// Clamps a joint vector into the limits.
    pub fn clamp(&self, q: &mut [f64]) {
        for (v, j) in q.iter_mut().zip(&self.joints) {
            *v = v.clamp(j.lower, j.upper);
        }
    }
}

/// A rigid frame from a translation and URDF roll-pitch-yaw.
fn frame(xyz: [f64; 3], rpy: [f64; 3]) -> DAffine3 {
    let rotation = DQuat::from_euler(EulerRot::ZYX, rpy[2], rpy[1], rpy[0]);
    DAffine3::from_rotation_translation(rotation, DVec3::from_array(xyz))
}

fn check_finite(owner: &str, field: &str, values: &[f64]) -> Result<(), MotionError> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(value) => Err(MotionError::InvalidEntry {
            owner: owner.to_string(),
            message: format!("{field} is not finite ({value})"),
        }),
        None => Ok(()),
    }
}

/// Which joint moves `link`: `None` for the base, `Some(i)` for the child of joint i.
fn link_joint(links: &[String], link: &str, owner: &str) -> Result<Option<usize>, MotionError> {
    match links.iter().position(|l| l == link) {
        Some(0) => Ok(None),
        Some(i) => Ok(Some(i - 1)),
        None => Err(MotionError::InvalidEntry {
            owner: owner.to_string(),
            message: format!(
                "link `{link}` is not in the chain (links: {})",
                links.join(", ")
            ),
        }),
    }
}
