//! Ground-truth targets read from the simulator, for the oracle run that
//! proves the world, the grasp from perception and the planner executor
//! (`pvla sim oracle`): the targets a perfect head would give, nothing more.
//!
//! The pick target is the point on top of the source's functional part
//! nearest the object's centre of mass (what a depth lookup at the right pixel
//! would give; grasping there keeps the torque on the pinch small: a spoon
//! pinched mid-handle swings its bowl down and slips), the place target the top
//! centre of the goal's functional part (the towel, the plate, the cube's top,
//! the basket's floor). Only positions are passed, as a learned pipeline
//! would: the grasp (yaw, centring, height) comes from perception.

use glam::DVec3;

use crate::episode::{Episode, GOAL, SOURCE};

/// Top centre of object `index`'s functional part, robot frame.
pub fn functional_top(episode: &Episode, index: usize) -> DVec3 {
    let (rotation, position) = episode.world.object_pose(index);
    let model = &episode.world.objects[index].model;
    let part = &model.parts[model.functional_part];
    let (_, half) = model.part_box(model.functional_part);
    let centre = position + rotation * part.offset;
    DVec3::new(centre.x, centre.y, centre.z + half.z)
}

/// Margin kept from the ends of the functional part, metres: half a pad's
/// width (1 cm) and 6 mm, so the pads stay off the neighbouring part.
const PART_END_MARGIN: f64 = 0.016;

/// The grasp point of object `index`: on top of its functional part, at the
/// part's point nearest the centre of mass (kept `PART_END_MARGIN` inside).
pub fn grasp_point(episode: &Episode, index: usize) -> DVec3 {
    let (rotation, position) = episode.world.object_pose(index);
    let model = &episode.world.objects[index].model;
    let part = &model.parts[model.functional_part];
    let part_rotation = rotation * part.rotation;
    let part_centre = position + rotation * part.offset;
    let half = part.primitive.mesh().aabb().1;
    let local = part_rotation.inverse() * (episode.world.center_of_mass(index) - part_centre);
    let clamp = |v: f64, h: f64| {
        let m = PART_END_MARGIN.min(h * 0.5);
        v.clamp(-h + m, h - m)
    };
    let on_part = part_centre
        + part_rotation * DVec3::new(clamp(local.x, half.x), clamp(local.y, half.y), 0.0);
    let (_, box_half) = model.part_box(model.functional_part);
    DVec3::new(on_part.x, on_part.y, part_centre.z + box_half.z)
}

/// The ground-truth targets of an episode, robot frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OracleTargets {
    pub pick: DVec3,
    pub place: DVec3,
}

/// The ground-truth pick and place of the episode as it is now.
pub fn ground_truth(episode: &Episode) -> OracleTargets {
    OracleTargets {
        pick: grasp_point(episode, SOURCE),
        place: functional_top(episode, GOAL),
    }
}
