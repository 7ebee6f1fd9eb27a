//! Ground-truth targets read from the simulator, for the oracle run that
//! proves the world, the grasp from perception and the planner executor
//! (`pvla sim oracle`): the targets a perfect head would give, nothing more.
//! They leave this crate as the lines of a targets file ([`targets_line`]),
//! which `pvla run --targets` reads in place of the heads: the oracle runs
//! through the runner's one episode loop, with the pipeline's camera,
//! `[grasp]`, executor and collision world, like any other run.
//!
//! The pick target is the point on top of the source's functional part
//! nearest the object's centre of mass (what a depth lookup at the right pixel
//! would give; grasping there keeps the torque on the pinch small: a spoon
//! pinched mid-handle swings its bowl down and slips), the place target the top
//! centre of the goal's functional part (the towel, the plate, the cube's top,
//! the basket's floor). Only positions are passed, as a learned pipeline
//! would: the grasp (yaw, centring, height) comes from perception.

use glam::DVec3;
use pvla_interface::EpisodeSpec;

use crate::SimError;
use crate::episode::{Episode, GOAL, SOURCE};
use crate::world::WidowXWorld;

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

/// The ground-truth targets of an episode with their normalized image points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectedTargets {
    pub targets: OracleTargets,
    pub pick_point: [f64; 2],
    pub place_point: [f64; 2],
}

/// Set `reference` to `spec` and read its ground-truth targets; `None` when
/// a target is behind the camera.
pub fn projected_targets(
    reference: &mut WidowXWorld,
    spec: &EpisodeSpec,
) -> Result<Option<ProjectedTargets>, SimError> {
    reference.start(spec)?;
    let targets = ground_truth(reference.episode().expect("start set the episode"));
    let camera = reference.camera();
    Ok(
        match (
            camera.project_normalized(targets.pick),
            camera.project_normalized(targets.place),
        ) {
            (Some(pick_point), Some(place_point)) => Some(ProjectedTargets {
                targets,
                pick_point,
                place_point,
            }),
            _ => None,
        },
    )
}

/// What a targets line's `source` says for these targets.
pub const TARGETS_SOURCE: &str = "widowx-sim ground truth";

/// The line of a targets file (`pvla run --targets`, the runner's
/// `targets` module) for episode `spec`: slots `pick` and `place`, each its
/// normalized image point and its robot-frame position, read from
/// `reference` set to the episode. A target behind the camera is an error
/// naming the episode.
pub fn targets_line(reference: &mut WidowXWorld, spec: &EpisodeSpec) -> Result<String, SimError> {
    let Some(t) = projected_targets(reference, spec)? else {
        return Err(SimError::InvalidArgument(format!(
            "task `{}` episode {}: a target is behind the camera",
            spec.task, spec.episode
        )));
    };
    let slot = |point: [f64; 2], position: DVec3| serde_json::json!({ "point": point, "position": position.to_array() });
    let mut line = serde_json::json!({
        "task": spec.task,
        "episode": spec.episode,
        "source": TARGETS_SOURCE,
        "slots": {
            "pick": slot(t.pick_point, t.targets.pick),
            "place": slot(t.place_point, t.targets.place),
        },
    });
    if let Some(seed) = spec.seed {
        line["seed"] = seed.into();
    }
    Ok(line.to_string())
}
