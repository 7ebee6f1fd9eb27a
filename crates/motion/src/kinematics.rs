//! Forward kinematics and the geometric Jacobian of a [`RobotModel`].
//!
//! All frames are in the base link frame (metres). The Jacobian is the
//! geometric one: column j maps joint j's velocity to the end effector's
//! linear velocity (of its origin) and angular velocity, both in the base frame.

use glam::{DAffine3, DQuat, DVec3};
use serde::{Deserialize, Serialize};

use crate::MotionError;
use crate::model::{JointType, RobotModel};

/// A rigid pose in the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: DVec3,
    pub orientation: DQuat,
}

impl Pose {
    pub fn new(position: DVec3, orientation: DQuat) -> Pose {
        Pose {
            position,
            orientation: orientation.normalize(),
        }
    }

    pub fn from_affine(frame: &DAffine3) -> Pose {
        Pose {
            position: frame.translation,
            orientation: DQuat::from_mat3(&frame.matrix3).normalize(),
        }
    }

    /// From a position and an xyzw quaternion (the `pvla_interface` order).
    pub fn from_position_xyzw(position: [f64; 3], xyzw: [f64; 4]) -> Pose {
        Pose::new(DVec3::from_array(position), DQuat::from_array(xyzw))
    }

    pub fn to_affine(&self) -> DAffine3 {
        DAffine3::from_rotation_translation(self.orientation, self.position)
    }
}

/// Every frame of the chain at one configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct ForwardKinematics {
    /// Base-frame pose of each joint's child link (index = joint index).
    pub link_frames: Vec<DAffine3>,
    /// Base-frame unit axis of each joint.
    pub joint_axes: Vec<DVec3>,
    /// Base-frame position of each joint's origin (a point on its axis).
    pub joint_origins: Vec<DVec3>,
    /// Base-frame pose of the end effector.
    pub end_effector: DAffine3,
}

/// A 6 x n geometric Jacobian, stored as columns.
#[derive(Debug, Clone, PartialEq)]
pub struct Jacobian {
    /// d(position)/dq_j for each joint j.
    pub linear: Vec<DVec3>,
    /// Angular velocity per unit dq_j for each joint j.
    pub angular: Vec<DVec3>,
}

impl RobotModel {
    /// All link frames and the end-effector frame at `q`.
    pub fn forward_kinematics(&self, q: &[f64]) -> Result<ForwardKinematics, MotionError> {
        self.check_joints(q, "joint configuration")?;
        Ok(self.fk(q))
    }

    /// The end-effector pose at `q`.
    pub fn end_effector_pose(&self, q: &[f64]) -> Result<Pose, MotionError> {
        Ok(Pose::from_affine(&self.forward_kinematics(q)?.end_effector))
    }

    /// The end effector's geometric Jacobian at `q`.
    pub fn jacobian(&self, q: &[f64]) -> Result<Jacobian, MotionError> {
        let fk = self.forward_kinematics(q)?;
        Ok(fk.end_effector_jacobian(self))
    }

    /// Forward kinematics for a joint vector already checked by the caller.
    pub(crate) fn fk(&self, q: &[f64]) -> ForwardKinematics {
        let n = self.dof();
        let mut link_frames = Vec::with_capacity(n);
        let mut joint_axes = Vec::with_capacity(n);
        let mut joint_origins = Vec::with_capacity(n);
        let mut parent = DAffine3::IDENTITY;
        for (joint, &value) in self.joints.iter().zip(q) {
            let joint_frame = parent * joint.origin;
            joint_axes.push(joint_frame.matrix3 * joint.axis);
            joint_origins.push(joint_frame.translation);
            parent = joint_frame * joint.motion(value);
            link_frames.push(parent);
        }
        let end_effector = link_frames[self.end_effector_joint] * self.end_effector_offset;
        ForwardKinematics {
            link_frames,
            joint_axes,
            joint_origins,
            end_effector,
        }
    }
}

impl ForwardKinematics {
    /// d(point)/dq for a point (base frame) rigidly attached to the child link
    /// of joint `link_joint`: joints after it do not move the point.
    pub fn point_jacobian(
        &self,
        model: &RobotModel,
        link_joint: usize,
        point: DVec3,
    ) -> Vec<DVec3> {
        (0..model.dof())
            .map(|j| {
                if j > link_joint {
                    return DVec3::ZERO;
                }
                match model.joints[j].joint_type {
                    JointType::Revolute => self.joint_axes[j].cross(point - self.joint_origins[j]),
                    JointType::Prismatic => self.joint_axes[j],
                }
            })
            .collect()
    }

    /// The end effector's geometric Jacobian.
    pub fn end_effector_jacobian(&self, model: &RobotModel) -> Jacobian {
        let linear = self.point_jacobian(
            model,
            model.end_effector_joint,
            self.end_effector.translation,
        );
        let angular = (0..model.dof())
            .map(|j| match model.joints[j].joint_type {
                JointType::Revolute if j <= model.end_effector_joint => self.joint_axes[j],
                _ => DVec3::ZERO,
            })
            .collect();
        Jacobian { linear, angular }
    }

    /// Base-frame centres and radii of the model's collision spheres, each with
    /// the joint whose child link carries it.
    pub fn spheres(&self, model: &RobotModel) -> Vec<(Option<usize>, DVec3, f64)> {
        model
            .spheres
            .iter()
            .map(|s| {
                let center = match s.joint {
                    Some(j) => self.link_frames[j].transform_point3(s.center),
                    None => s.center,
                };
                (s.joint, center, s.radius)
            })
            .collect()
    }
}
