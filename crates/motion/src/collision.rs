//! Scene obstacles as oriented boxes, and exact sphere-box signed distances.
//!
//! The planner approximates each link by spheres (from the robot file), so a
//! link-obstacle distance is a point-box signed distance minus a radius. The
//! gradient is the unit direction in which the distance grows fastest, which
//! the IK and trajectory QPs use to linearise the constraint d(q) >= margin.

use glam::{DQuat, DVec3};
use pvla_interface::SceneBox;
use serde::{Deserialize, Serialize};

use crate::MotionError;
use crate::kinematics::ForwardKinematics;
use crate::model::RobotModel;

/// An oriented box in the base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OrientedBox {
    pub name: String,
    pub center: DVec3,
    pub half_extents: DVec3,
    pub orientation: DQuat,
}

impl OrientedBox {
    /// Checks that every number is finite, the half extents positive and the
    /// quaternion of unit length (to 1e-3), then normalises it.
    pub fn new(
        name: &str,
        center: DVec3,
        half_extents: DVec3,
        orientation: DQuat,
    ) -> Result<OrientedBox, MotionError> {
        let invalid = |message: String| MotionError::InvalidObstacle {
            name: name.to_string(),
            message,
        };
        if !center.is_finite() {
            return Err(invalid(format!("centre {center} is not finite")));
        }
        if !half_extents.is_finite() || half_extents.min_element() <= 0.0 {
            return Err(invalid(format!(
                "half extents {half_extents} must be finite and positive"
            )));
        }
        if !orientation.is_finite() || (orientation.length() - 1.0).abs() > 1e-3 {
            return Err(invalid(format!(
                "orientation {orientation} is not a unit quaternion"
            )));
        }
        Ok(OrientedBox {
            name: name.to_string(),
            center,
            half_extents,
            orientation: orientation.normalize(),
        })
    }

    /// An axis-aligned box.
    pub fn axis_aligned(
        name: &str,
        center: DVec3,
        half_extents: DVec3,
    ) -> Result<OrientedBox, MotionError> {
        OrientedBox::new(name, center, half_extents, DQuat::IDENTITY)
    }

    /// Signed distance from `point` to the box surface (negative inside) and
    /// its gradient (a unit vector in the base frame).
    pub fn signed_distance(&self, point: DVec3) -> (f64, DVec3) {
        let local = self.orientation.inverse() * (point - self.center);
        let excess = local.abs() - self.half_extents;
        let outside = excess.max(DVec3::ZERO);
        let outside_len = outside.length();
        let sign = DVec3::new(local.x.signum(), local.y.signum(), local.z.signum());
        if outside_len > 0.0 {
            let gradient = self.orientation * (outside * sign / outside_len);
            return (outside_len, gradient);
        }
        // Inside: the nearest face is the one with the largest (least
        // negative) excess; the distance grows along its outward normal.
        let axis = if excess.x >= excess.y && excess.x >= excess.z {
            DVec3::X * sign.x
        } else if excess.y >= excess.z {
            DVec3::Y * sign.y
        } else {
            DVec3::Z * sign.z
        };
        (excess.max_element(), self.orientation * axis)
    }
}

impl TryFrom<&SceneBox> for OrientedBox {
    type Error = MotionError;

    fn try_from(b: &SceneBox) -> Result<OrientedBox, MotionError> {
        OrientedBox::new(
            &b.name,
            DVec3::from_array(b.center),
            DVec3::from_array(b.half_extents),
            DQuat::from_array(b.orientation_xyzw),
        )
    }
}

/// One sphere-obstacle distance at a configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SphereDistance {
    /// Index into the model's spheres.
    pub sphere: usize,
    pub obstacle: usize,
    pub distance: f64,
    /// Unit gradient of the distance w.r.t. the sphere centre (base frame).
    pub normal: DVec3,
    pub center: DVec3,
}

/// Every sphere-obstacle distance below `activation` at the configuration `fk`.
pub(crate) fn close_pairs(
    model: &RobotModel,
    fk: &ForwardKinematics,
    obstacles: &[OrientedBox],
    activation: f64,
) -> Vec<SphereDistance> {
    let mut pairs = Vec::new();
    for (sphere, (_, center, radius)) in fk.spheres(model).into_iter().enumerate() {
        for (obstacle, o) in obstacles.iter().enumerate() {
            let (d, normal) = o.signed_distance(center);
            let distance = d - radius;
            if distance < activation {
                pairs.push(SphereDistance {
                    sphere,
                    obstacle,
                    distance,
                    normal,
                    center,
                });
            }
        }
    }
    pairs
}

/// The smallest exact sphere-obstacle distance at `fk` (`f64::INFINITY` with
/// no obstacles or no spheres).
pub(crate) fn min_distance(
    model: &RobotModel,
    fk: &ForwardKinematics,
    obstacles: &[OrientedBox],
) -> f64 {
    let mut min = f64::INFINITY;
    for (_, center, radius) in fk.spheres(model) {
        for o in obstacles {
            min = min.min(o.signed_distance(center).0 - radius);
        }
    }
    min
}

impl RobotModel {
    /// The smallest signed distance between the robot's collision spheres and
    /// the obstacles at `q` (negative: penetration).
    pub fn min_obstacle_distance(
        &self,
        q: &[f64],
        obstacles: &[OrientedBox],
    ) -> Result<f64, MotionError> {
        let fk = self.forward_kinematics(q)?;
        Ok(min_distance(self, &fk, obstacles))
    }
}
