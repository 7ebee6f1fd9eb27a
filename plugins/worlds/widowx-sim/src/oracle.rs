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
use pvla_executors::{DriveLimits, DriveReport, Executor, World, drive};
use pvla_geometry::GraspOptions;
use pvla_geometry::boundary::{
    camera_of, collision_from_observation, grasp_from_observation, tabletop_obstacle_options,
};
use pvla_interface::{
    CollisionSource, CollisionWorld, EpisodeSpec, Failure, FailureStage, GeometryKind, SlotTarget,
};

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

/// One oracle episode's result.
#[derive(Debug, Clone, PartialEq)]
pub struct OracleResult {
    pub episode: u32,
    pub success: bool,
    pub failure: Option<Failure>,
    pub planning_s: f64,
    /// The drive loop's report, when the episode got that far.
    pub report: Option<DriveReport>,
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

/// One oracle episode on the built-in world: its ground-truth targets, then
/// [`run_with_targets`].
pub fn run_episode(
    world: &mut WidowXWorld,
    planner: &mut dyn Executor,
    spec: &EpisodeSpec,
    collision: CollisionSource,
) -> Result<OracleResult, SimError> {
    match projected_targets(world, spec)? {
        Some(targets) => run_with_targets(world, planner, spec, &targets, collision),
        None => Ok(OracleResult {
            episode: spec.episode,
            success: false,
            failure: Some(Failure {
                stage: FailureStage::Other,
                reason: "a target is behind the camera".into(),
            }),
            planning_s: 0.0,
            report: None,
        }),
    }
}

/// `targets` on `world` (any world: built in, a plugin, remote): reset,
/// the grasp from perception (or the world's hint when it offers one), the
/// collision world, then the same drive loop `pvla run` uses.
pub fn run_with_targets(
    world: &mut dyn World,
    planner: &mut dyn Executor,
    spec: &EpisodeSpec,
    targets: &ProjectedTargets,
    collision: CollisionSource,
) -> Result<OracleResult, SimError> {
    let sim = |e: pvla_executors::ExecutorError| SimError::InvalidArgument(e.to_string());
    let observation = world.reset(spec).map_err(sim)?;
    let ProjectedTargets {
        targets,
        pick_point,
        place_point,
    } = *targets;
    let failed = |stage, reason: String| OracleResult {
        episode: spec.episode,
        success: false,
        failure: Some(Failure { stage, reason }),
        planning_s: 0.0,
        report: None,
    };
    let (intrinsics, robot_from_camera) =
        camera_of(&observation.camera).map_err(|e| SimError::InvalidArgument(e.to_string()))?;
    let grasp = if world
        .describe()
        .capabilities
        .iter()
        .any(|c| c == "grasp_hint")
    {
        world
            .grasp_hint(targets.pick.to_array())
            .map_err(|e| e.to_string())
    } else {
        grasp_from_observation(
            &observation,
            &intrinsics,
            &robot_from_camera,
            pick_point,
            None,
            &GraspOptions::default(),
        )
        .map_err(|e| format!("grasp from perception: {e}"))
    };
    let grasp = match grasp {
        Ok(g) => g,
        Err(why) => return Ok(failed(FailureStage::Grasp, why)),
    };
    let collision = match collision {
        CollisionSource::Depth => CollisionWorld {
            source: CollisionSource::Depth,
            obstacles: match collision_from_observation(
                &observation,
                &intrinsics,
                &robot_from_camera,
                &tabletop_obstacle_options()
                    .map_err(|e| SimError::InvalidArgument(e.to_string()))?,
            ) {
                Ok(o) => o,
                Err(why) => {
                    return Ok(failed(
                        FailureStage::Other,
                        format!("collision world from depth: {why}"),
                    ));
                }
            },
        },
        CollisionSource::Simulator => CollisionWorld {
            source: CollisionSource::Simulator,
            obstacles: world.collision_boxes().map_err(sim)?,
        },
        CollisionSource::None => CollisionWorld::empty(),
    };
    let target = |slot: &str, position: glam::DVec3, image_point, grasp| SlotTarget {
        slot: slot.into(),
        head: "oracle".into(),
        kind: GeometryKind::Point,
        position: position.to_array(),
        orientation_xyzw: None,
        image_point,
        heatmap: None,
        trajectory: None,
        grasp,
    };
    let report = drive(
        world,
        planner,
        spec,
        vec![
            target("pick", targets.pick, pick_point, Some(grasp)),
            target("place", targets.place, place_point, None),
        ],
        &observation,
        collision,
        DriveLimits::default(),
    )
    .map_err(sim)?;
    Ok(OracleResult {
        episode: spec.episode,
        success: report.outcome.success,
        failure: report.outcome.failure.clone(),
        planning_s: report.outcome.timings.planning_s,
        report: Some(report),
    })
}
