//! What every top-down pick-and-place planner executor shares, whichever way
//! it moves the tool (joint trajectories in `motion-planner`, end-effector
//! deltas in `cartesian-planner`, the `openpi` handoff through
//! `motion-planner`):
//!
//! - [`PickPlaceTargets`]: what it reads from its slot targets: the pinch
//!   point and yaw of the PICK grasp, the PLACE point, and the tool heights
//!   at the grasp and at the release, so every planner puts the tool at the
//!   same places;
//! - [`Segment`]: the segments it runs, in order, with the failure stage
//!   each one counts at and the gripper command of the gripper segments.

use glam::{DQuat, DVec2, DVec3};
use pvla_interface::{ExecuteRequest, FailureStage, GraspPose, GripperAction, SlotTarget};

use pvla_execution::ExecutionError;

/// Gap under the held object when it is released, metres.
pub const RELEASE_GAP: f64 = 0.01;
/// Lowest tool point above the support, metres.
pub const MIN_EE_HEIGHT: f64 = 0.002;

/// Where a top-down pick-and-place goes, from the slot targets alone: what
/// every pick-and-place executor reads the same way (`motion-planner`,
/// `cartesian-planner`, the `openpi` handoff through `motion-planner`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PickPlaceTargets {
    /// The grasp's pinch point (the tool goes to `grasp_z` above it).
    pub pinch: DVec3,
    /// Yaw of the top-down grasp: the PICK slot's orientation, else the
    /// grasp's.
    pub yaw: f64,
    /// Height of the tool at the grasp, at least 2 mm above the support.
    pub grasp_z: f64,
    /// Where the pinch goes over at the release: the PLACE point, moved by
    /// the held object's offset from the pinch when the grasp carries its
    /// `object_centre` (the object's centre, not the pinch, lands on the
    /// point; the yaw is held from the grasp to the release, so the offset
    /// is the same in the robot frame).
    pub place: DVec3,
    /// The PLACE slot's point itself (`place` before the object's offset):
    /// what a planner that measures the held object again moves from.
    pub place_point: DVec3,
    /// Height of the support the object was picked from (the grasp's).
    pub support_z: f64,
    /// The held object's footprint centre (x, y) the grasp measured, when
    /// it carries one (then `place` is moved from `place_point` by it).
    pub object_centre: Option<DVec2>,
    /// Height of the tool when the held object is released above `place`.
    pub release_z: f64,
    /// The grasp's jaw opening, metres.
    pub opening_m: f64,
}

impl PickPlaceTargets {
    /// Reads the PICK target with its grasp and the PLACE target of
    /// `request`; `executor` names the caller in errors.
    pub fn from_request(
        executor: &str,
        request: &ExecuteRequest,
    ) -> Result<PickPlaceTargets, ExecutionError> {
        let pick = slot(executor, request, "pick")?;
        let place = slot(executor, request, "place")?;
        let grasp: &GraspPose = pick.grasp.as_ref().ok_or_else(|| {
            ExecutionError::InvalidRequest(format!(
                "{}: slot `pick` carries no grasp (the runner computes one for slots described with grasp = true)",
                executor
            ))
        })?;
        let finite = |v: &[f64], what: &str| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(ExecutionError::InvalidRequest(format!(
                    "{}: {what} {v:?} is not finite",
                    executor
                )))
            }
        };
        finite(&grasp.position, "slot `pick` grasp position")?;
        finite(
            &[grasp.yaw, grasp.support_z],
            "slot `pick` grasp yaw/support",
        )?;
        finite(&place.position, "slot `place` position")?;
        let yaw = match pick.orientation_xyzw {
            Some(q) => {
                finite(&q, "slot `pick` orientation")?;
                let y = DQuat::from_array(q).normalize() * DVec3::Y;
                (-y.x).atan2(y.y)
            }
            None => grasp.yaw,
        };
        let pinch = DVec3::from_array(grasp.position);
        let grasp_z = pinch.z.max(grasp.support_z + MIN_EE_HEIGHT);
        // How far the pinch sits above the held object's bottom (the support).
        let held_offset = (grasp_z - grasp.support_z).max(0.0);
        let place_point = DVec3::from_array(place.position);
        let mut place = place_point;
        if let Some(centre) = grasp.object_centre {
            place.x += pinch.x - centre[0];
            place.y += pinch.y - centre[1];
        }
        let release_z = (place.z + held_offset + RELEASE_GAP).max(MIN_EE_HEIGHT);
        Ok(PickPlaceTargets {
            pinch,
            yaw,
            grasp_z,
            place,
            place_point,
            support_z: grasp.support_z,
            object_centre: grasp.object_centre.map(DVec2::from_array),
            release_z,
            opening_m: grasp.opening_m,
        })
    }
}

/// The target of slot `name` in `request`; `executor` names the caller in errors.
pub fn slot<'a>(
    executor: &str,
    request: &'a ExecuteRequest,
    name: &str,
) -> Result<&'a SlotTarget, ExecutionError> {
    request
        .targets
        .iter()
        .find(|t| t.slot == name)
        .ok_or_else(|| {
            ExecutionError::InvalidRequest(format!(
                "{executor} needs a `{name}` target; the request has [{}]",
                request
                    .targets
                    .iter()
                    .map(|t| t.slot.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })
}

/// The segments of a pick-and-place, in order ([`Segment::ALL`]). A planner
/// whose gripper starts open runs them from [`Segment::Approach`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Segment {
    /// Open the jaws (to the grasp's opening, or fully).
    Open,
    /// Above the pinch point, at the approach height.
    Approach,
    /// Down to the grasp height.
    Descend,
    /// Close the jaws.
    Close,
    /// Up with the object.
    Lift,
    /// Over the release point.
    Transfer,
    /// Down to the release height.
    Lower,
    /// Open the jaws.
    Release,
    /// Up and away.
    Retreat,
}

impl Segment {
    /// Every segment, in the order they run.
    pub const ALL: [Segment; 9] = [
        Segment::Open,
        Segment::Approach,
        Segment::Descend,
        Segment::Close,
        Segment::Lift,
        Segment::Transfer,
        Segment::Lower,
        Segment::Release,
        Segment::Retreat,
    ];

    /// Its name in records and failure reasons (`approach: ...`).
    pub fn name(self) -> &'static str {
        match self {
            Segment::Open => "open",
            Segment::Approach => "approach",
            Segment::Descend => "descend",
            Segment::Close => "close",
            Segment::Lift => "lift",
            Segment::Transfer => "transfer",
            Segment::Lower => "lower",
            Segment::Release => "release",
            Segment::Retreat => "retreat",
        }
    }

    /// The stage a failure of this segment is counted at.
    pub fn stage(self) -> FailureStage {
        match self {
            Segment::Open | Segment::Approach | Segment::Descend | Segment::Close => {
                FailureStage::Grasp
            }
            Segment::Lift | Segment::Transfer => FailureStage::Transfer,
            Segment::Lower | Segment::Release | Segment::Retreat => FailureStage::Place,
        }
    }

    /// The gripper command of a gripper segment.
    pub fn gripper(self) -> Option<GripperAction> {
        match self {
            Segment::Open | Segment::Release => Some(GripperAction::Open),
            Segment::Close => Some(GripperAction::Close),
            _ => None,
        }
    }

    /// Whether the object is in the gripper during the segment.
    pub fn carrying(self) -> bool {
        matches!(self, Segment::Lift | Segment::Transfer | Segment::Lower)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A request whose grasp holds the object at (0.40, 0.10), its centre
    /// where `object_centre` says.
    fn request(object_centre: &str) -> ExecuteRequest {
        let target = |slot: &str, position: &str, grasp: &str| {
            format!(
                r#"{{"slot": "{slot}", "head": "test", "kind": "point", "position": {position}, "image_point": [0.5, 0.5]{grasp}}}"#
            )
        };
        let grasp = format!(
            r#", "grasp": {{"position": [0.40, 0.10, 0.03], "closing_axis": [0.0, 1.0, 0.0], "yaw": 0.0, "object_width_m": 0.005, "opening_m": 0.02, "support_z": 0.0, "surface_z": 0.05, "source": "perception"{object_centre}}}"#
        );
        let json = format!(
            r#"{{"step": 0, "targets": [{}, {}], "robot": {{"joint_names": [], "positions": []}}, "collision": {{"source": "none", "obstacles": []}}}}"#,
            target("pick", "[0.40, 0.10, 0.05]", &grasp),
            target("place", "[0.60, -0.10, 0.01]", "")
        );
        serde_json::from_str(&json).unwrap_or_else(|e| panic!("{e}: {json}"))
    }

    #[test]
    fn the_release_puts_the_object_centre_over_the_place_point_when_given() {
        let pinch = PickPlaceTargets::from_request("test", &request("")).unwrap();
        assert_eq!(pinch.place, DVec3::new(0.60, -0.10, 0.01));
        // Held 6 cm in front of its centre: the pinch is released 6 cm in
        // front of the PLACE point, so the centre lands on it.
        let centred =
            PickPlaceTargets::from_request("test", &request(r#", "object_centre": [0.46, 0.10]"#))
                .unwrap();
        assert!((centred.place - DVec3::new(0.54, -0.10, 0.01)).length() < 1e-12);
        assert_eq!(centred.place_point, pinch.place);
        assert_eq!(centred.release_z, pinch.release_z);
    }
}
