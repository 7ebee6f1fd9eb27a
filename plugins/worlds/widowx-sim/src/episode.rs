//! One episode of a Bridge task: the world, the clock, the success checks.
//!
//! Time runs in physics steps (500 Hz); every 100 physics steps is one
//! control step (5 Hz), at which the task's success check and the grasp
//! counter are evaluated, as SimplerEnv does every step. The episode ends at
//! the task's step limit; the flags of the last control step are the result.

use glam::{DAffine3, DQuat, DVec3};
use pvla_interface::{RobotState, SceneBox};
use pvla_motion::RobotModel;

use crate::SimError;
use crate::arm::{self, FINGER_MAX, Finger, LinkRef};
use crate::mesh::{Primitive, TriMesh};
use crate::objects::ObjectModel;
use crate::physics::{ArmFrames, GripperCommand, TABLE_CENTER, TABLE_HALF, World};
use crate::render::{self, Frame, Lighting, RenderItem};
use crate::success::{self, Criteria, Measurement, SuccessFlags};
use crate::tasks::{Assignment, CONTROL_HZ, Layout, PHYSICS_HZ};
use pvla_geometry::PosedCamera;

/// SimplerEnv's initial arm configuration (6 arm joints; fingers open).
pub const INITIAL_QPOS: [f64; 6] = [-0.0184, 0.0399, 0.2224, -0.0046, 1.3652, 0.0015];
/// Physics steps per control step.
pub const PHYSICS_PER_CONTROL: u64 = (PHYSICS_HZ / CONTROL_HZ) as u64;
/// Instance ids in rendered frames.
pub const TABLE_INSTANCE: u16 = 1;
pub const ROBOT_INSTANCE: u16 = 2;
/// Object `i` is drawn with instance id `OBJECT_INSTANCE_BASE + i`.
pub const OBJECT_INSTANCE_BASE: u16 = 10;
/// Index of the source and goal objects in [`Episode::world`]'s objects.
pub const SOURCE: usize = 0;
pub const GOAL: usize = 1;

const TABLE_COLOR: [f32; 3] = [0.62, 0.50, 0.36];

/// Link frames of the arm at `q` (6 joints).
pub fn link_frames(robot: &RobotModel, q: &[f64]) -> Result<[DAffine3; 6], SimError> {
    let fk = robot
        .forward_kinematics(q)
        .map_err(|e| SimError::InvalidArgument(format!("forward kinematics at {q:?}: {e}")))?;
    fk.link_frames
        .get(..6)
        .and_then(|f| <[DAffine3; 6]>::try_from(f).ok())
        .ok_or_else(|| {
            SimError::InvalidArgument(format!(
                "robot `{}` has {} links, the WidowX sim needs 6",
                robot.name,
                fk.link_frames.len()
            ))
        })
}

/// The meshes of everything drawn, built once per episode.
struct SceneMeshes {
    table: TriMesh,
    arm: Vec<TriMesh>,
    pad: TriMesh,
    finger_bar: TriMesh,
    objects: Vec<Vec<TriMesh>>,
}

/// A running episode.
pub struct Episode {
    pub assignment: Assignment,
    pub layout: Layout,
    pub robot: RobotModel,
    pub world: World,
    /// Current arm joint positions.
    q: Vec<f64>,
    meshes: SceneMeshes,
    grasp_steps: u32,
    flags: SuccessFlags,
    /// Source position at every control step so far.
    source_track: Vec<DVec3>,
}

impl Episode {
    /// Set up `assignment` with `layout`, the arm at SimplerEnv's initial qpos.
    pub fn new(assignment: Assignment, layout: Layout) -> Result<Episode, SimError> {
        let robot = RobotModel::wx250s();
        let q = INITIAL_QPOS.to_vec();
        let frames = ArmFrames {
            links: link_frames(&robot, &q)?,
            fingers: [FINGER_MAX, FINGER_MAX],
        };
        let mut objects = Vec::with_capacity(2 + layout.distractors.len());
        let place = |model: ObjectModel, p: &crate::tasks::Placement| {
            let z = model.half_extents().z + 0.0005;
            (
                model,
                DVec3::new(p.xy[0], p.xy[1], z),
                DQuat::from_rotation_z(p.yaw),
            )
        };
        objects.push(place(ObjectModel::of(assignment.source), &layout.source));
        objects.push(place(ObjectModel::of(assignment.goal), &layout.goal));
        for (kind, p) in &layout.distractors {
            objects.push(place(ObjectModel::of(*kind), p));
        }
        let meshes = SceneMeshes {
            table: Primitive::Box { half: TABLE_HALF }
                .mesh()
                .transformed(DQuat::IDENTITY, TABLE_CENTER),
            arm: arm::link_solids()
                .iter()
                .map(|s| s.primitive.mesh().transformed(s.rotation, s.offset))
                .collect(),
            pad: Primitive::Box {
                half: arm::PAD_HALF,
            }
            .mesh(),
            finger_bar: {
                let (p, offset) = arm::finger_bar();
                p.mesh().transformed(DQuat::IDENTITY, offset)
            },
            objects: objects.iter().map(|(m, _, _)| m.part_meshes()).collect(),
        };
        let world = World::new(objects, frames);
        let mut episode = Episode {
            assignment,
            layout,
            robot,
            world,
            q,
            meshes,
            grasp_steps: 0,
            flags: SuccessFlags::default(),
            source_track: Vec::new(),
        };
        // Let the objects settle on the table before the clock starts.
        for _ in 0..PHYSICS_PER_CONTROL {
            episode.world.step();
        }
        episode
            .source_track
            .push(episode.world.object_pose(SOURCE).1);
        Ok(episode)
    }

    /// Control steps since the start.
    pub fn control_steps(&self) -> u64 {
        self.world.steps().saturating_sub(PHYSICS_PER_CONTROL) / PHYSICS_PER_CONTROL
    }

    /// Whether the step limit is reached.
    pub fn finished(&self) -> bool {
        self.control_steps() >= u64::from(self.assignment.max_steps())
    }

    pub fn q(&self) -> &[f64] {
        &self.q
    }

    /// Move the arm to `q` over the next physics step and advance it.
    pub fn step_to(&mut self, q: &[f64]) -> Result<(), SimError> {
        let links = link_frames(&self.robot, q)?;
        self.q.clear();
        self.q.extend_from_slice(q);
        self.world.set_arm_links(links);
        self.step();
        Ok(())
    }

    /// Advance one physics step with the arm where it is.
    pub fn step(&mut self) {
        self.world.step();
        if self.world.steps().is_multiple_of(PHYSICS_PER_CONTROL) {
            self.control_step();
        }
    }

    pub fn set_gripper(&mut self, command: GripperCommand) {
        self.world.set_gripper(command);
    }

    fn control_step(&mut self) {
        let m = self.measurement();
        self.grasp_steps = if m.grasped { self.grasp_steps + 1 } else { 0 };
        let criteria = Criteria {
            z_threshold: self.assignment.z_threshold(),
            exclusive_contact: self.assignment.requires_exclusive_contact(),
        };
        self.flags = success::check(&criteria, &m, self.grasp_steps);
        self.source_track.push(m.source_position);
    }

    /// What the success check reads now.
    pub fn measurement(&self) -> Measurement {
        let objects = &self.world.objects;
        Measurement {
            source_position: self.world.object_pose(SOURCE).1,
            target_position: self.world.object_pose(GOAL).1,
            source_half_extents: objects[SOURCE].model.half_extents(),
            target_half_extents: objects[GOAL].model.half_extents(),
            source_touches_other: self.world.touches_other_than(SOURCE, GOAL),
            grasped: self.world.fingers_touching(SOURCE) == [true, true],
        }
    }

    /// The flags of the last control step.
    pub fn flags(&self) -> SuccessFlags {
        self.flags
    }

    /// Whether both fingers touch the source now.
    pub fn source_grasped(&self) -> bool {
        self.world.fingers_touching(SOURCE) == [true, true]
    }

    /// Source positions at every control step so far.
    pub fn source_track(&self) -> &[DVec3] {
        &self.source_track
    }

    /// Robot state at the boundary.
    pub fn robot_state(&self) -> RobotState {
        let mut joint_names = self.robot.joint_names();
        joint_names.push("left_finger".into());
        joint_names.push("right_finger".into());
        let mut positions = self.q.clone();
        positions.extend(self.world.frames().fingers);
        RobotState {
            joint_names,
            positions,
            end_effector: None,
        }
    }

    /// Obstacles as boxes in the robot frame: the table and one box per part
    /// of every object, named `<object>/<part>`.
    pub fn scene_boxes(&self) -> Vec<SceneBox> {
        let mut boxes = vec![SceneBox {
            name: "table".into(),
            center: TABLE_CENTER.to_array(),
            half_extents: TABLE_HALF.to_array(),
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        }];
        for (i, object) in self.world.objects.iter().enumerate() {
            let (rotation, position) = self.world.object_pose(i);
            let name = object_key(&object.model);
            for part in &object.model.parts {
                let q = rotation * part.rotation;
                // The part's box in its own axes: primitives are centred on
                // their origin, so the box is the primitive's extent there.
                let part_half = part.primitive.mesh().aabb().1;
                boxes.push(SceneBox {
                    name: format!("{name}/{}", part.name),
                    center: (position + rotation * part.offset).to_array(),
                    half_extents: part_half.to_array(),
                    orientation_xyzw: [q.x, q.y, q.z, q.w],
                });
            }
        }
        boxes
    }

    /// Render the scene as it is now.
    pub fn render(&self, camera: &PosedCamera, lighting: &Lighting) -> Frame {
        let mut items = Vec::with_capacity(64);
        items.push(RenderItem {
            mesh: &self.meshes.table,
            rotation: DQuat::IDENTITY,
            translation: DVec3::ZERO,
            color: TABLE_COLOR,
            instance: TABLE_INSTANCE,
            part: 0,
        });
        let frames = self.world.frames();
        for (solid, mesh) in self.world.arm_solids().iter().zip(&self.meshes.arm) {
            let frame = match solid.link {
                LinkRef::Base => DAffine3::IDENTITY,
                LinkRef::Joint(j) => frames.links[j],
            };
            let (_, rotation, translation) = frame.to_scale_rotation_translation();
            items.push(RenderItem {
                mesh,
                rotation,
                translation,
                color: solid.color,
                instance: ROBOT_INSTANCE,
                part: 0,
            });
        }
        for finger in Finger::BOTH {
            let pad = arm::pad_frame(&frames.links[5], finger, frames.fingers[finger.index()]);
            let (_, rotation, translation) = pad.to_scale_rotation_translation();
            for mesh in [&self.meshes.pad, &self.meshes.finger_bar] {
                items.push(RenderItem {
                    mesh,
                    rotation,
                    translation,
                    color: [0.22, 0.22, 0.24],
                    instance: ROBOT_INSTANCE,
                    part: 1,
                });
            }
        }
        for (i, object) in self.world.objects.iter().enumerate() {
            let (rotation, translation) = self.world.object_pose(i);
            for (p, (part, mesh)) in object
                .model
                .parts
                .iter()
                .zip(&self.meshes.objects[i])
                .enumerate()
            {
                items.push(RenderItem {
                    mesh,
                    rotation,
                    translation,
                    color: part.color,
                    instance: OBJECT_INSTANCE_BASE + i as u16,
                    part: p as u8,
                });
            }
        }
        render::render(camera, &items, lighting)
    }

    /// The instance id object `index` is drawn with.
    pub fn instance_of(index: usize) -> u16 {
        OBJECT_INSTANCE_BASE + index as u16
    }

    /// The gripper's current command.
    pub fn gripper(&self) -> GripperCommand {
        self.world.gripper_command()
    }
}

/// A short key for an object, used in obstacle names.
pub fn object_key(model: &ObjectModel) -> String {
    model
        .description
        .trim_start_matches("the ")
        .replace(' ', "_")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SimplerEnv's initial qpos puts the gripper about (0.292, -0.006, 0.135)
    /// with the tool pointing down (REFERENCE.md section 3).
    #[test]
    fn initial_arm_pose_matches_reference() {
        let robot = RobotModel::wx250s();
        let links = link_frames(&robot, &INITIAL_QPOS).unwrap();
        let ee = links[5].transform_point3(DVec3::new(arm::EE_OFFSET, 0.0, 0.0));
        assert!(
            (ee - DVec3::new(0.29207, -0.00609, 0.13532)).length() < 2e-3,
            "{ee}"
        );
        assert!(links[5].matrix3.x_axis.z < -0.95);
    }

    /// Instance ids in a rendered frame sit where the camera projects each
    /// object's centre.
    #[test]
    fn instance_ids_match_projected_centres() {
        for task in crate::tasks::Task::ALL {
            let episode =
                Episode::new(task.assignment(), task.canonical_layout(3).unwrap()).unwrap();
            let camera = crate::camera::simpler_camera(320, 240).unwrap();
            let frame = episode.render(&camera, &Lighting::default());
            for index in [SOURCE, GOAL] {
                let (_, centre) = episode.world.object_pose(index);
                let top = centre + DVec3::Z * episode.world.objects[index].model.half_extents().z;
                let (pixel, _) = camera.project(top).unwrap();
                let (u, v) = (pixel.u(), pixel.v());
                let i = v.round() as usize * 320 + u.round() as usize;
                assert_eq!(
                    frame.instance[i],
                    Episode::instance_of(index),
                    "{}: object {index} at pixel ({u:.1}, {v:.1})",
                    task.key()
                );
            }
            assert!(frame.instance.contains(&ROBOT_INSTANCE));
            assert!(frame.instance.contains(&TABLE_INSTANCE));
        }
    }
}
