//! Ground-truth targets read from the simulator, and the oracle run over the
//! canonical episodes that proves the simulator and the planner.
//!
//! The pick target is the point on top of the source's functional part
//! nearest the object's centre of mass (what a depth lookup at the right pixel
//! would give; grasping there keeps the torque on the pinch small: a spoon
//! pinched mid-handle swings its bowl down and slips), the place target the top
//! centre of the goal's functional part (the towel, the plate, the cube's top,
//! the basket's floor). Only positions are passed, as a learned pipeline
//! would: the executor works out the grasp yaw itself.

use glam::DVec3;
use pvla_contracts::EpisodeSpec;

use crate::SimError;
use crate::episode::{Episode, GOAL, SOURCE};
use crate::executor::{PickPlace, RunReport, SimConfig, WidowXSim};
use crate::tasks::{EPISODES_PER_TASK, Task};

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

/// The ground-truth pick and place of the episode as it is now.
pub fn ground_truth(episode: &Episode) -> PickPlace {
    PickPlace {
        pick: grasp_point(episode, SOURCE),
        pick_orientation: None,
        place: functional_top(episode, GOAL),
    }
}

/// One oracle episode.
#[derive(Debug, Clone, PartialEq)]
pub struct OracleEpisode {
    pub task: Task,
    pub episode: u32,
    pub report: RunReport,
}

/// Run the oracle on `episodes` of `task`.
pub fn run_task(
    task: Task,
    episodes: std::ops::Range<u32>,
) -> Result<Vec<OracleEpisode>, SimError> {
    if episodes.end > EPISODES_PER_TASK {
        return Err(SimError::EpisodeOutOfRange {
            task: task.key().into(),
            episode: episodes.end - 1,
            count: EPISODES_PER_TASK,
        });
    }
    run_specs(
        task,
        episodes.map(|episode| EpisodeSpec {
            task: task.key().into(),
            episode,
            seed: None,
        }),
    )
}

/// Run the oracle on `count` random layouts of `task` (no distractors):
/// episode `i` is the layout of `EpisodeSpec { seed: Some(seed + i) }`, so
/// any one of them can be replayed through the executor's `reset`.
pub fn run_random(task: Task, seed: u64, count: u32) -> Result<Vec<OracleEpisode>, SimError> {
    run_specs(
        task,
        (0..count).map(|i| EpisodeSpec {
            task: task.key().into(),
            episode: i,
            seed: Some(seed.wrapping_add(u64::from(i))),
        }),
    )
}

fn run_specs(
    task: Task,
    specs: impl Iterator<Item = EpisodeSpec>,
) -> Result<Vec<OracleEpisode>, SimError> {
    let mut sim = WidowXSim::new(SimConfig {
        width: 160,
        height: 120,
    })?;
    specs
        .map(|spec| {
            sim.start(&spec)?;
            let targets = ground_truth(sim.episode().expect("start set the episode"));
            Ok(OracleEpisode {
                task,
                episode: spec.episode,
                report: sim.run(&targets)?,
            })
        })
        .collect()
}
