//! The rapier3d world of one episode: table, arm, finger pads and objects.
//!
//! The arm's links are kinematic position-based bodies that follow the
//! planned joint trajectory: they push objects through real contacts but are
//! not pushed back. The two finger pads are kinematic too and close like the
//! WidowX's position-controlled gripper servo with a force limit: the fingers
//! are coupled (one servo drives both) and move in at [`FINGER_SPEED`] until
//! both pads touch an object, then creep in at [`SQUEEZE_SPEED`] until the
//! pads' mean normal force reaches [`GRIP_FORCE`], hold there, and back off
//! when the force rises above the band. Fingers that meet nothing close
//! fully. Objects are dynamic; a grasp holds only by contact and friction.
//! There is no grasp aid of any kind.
//!
//! Why a force limit rather than a fixed squeeze past first contact: the
//! pads are kinematic, so a squeeze is a penetration the solver never
//! resolves. The former 3 mm squeeze past first contact ran the pads into
//! their closed stop on the 1.4 cm spoon handle, about 3 mm deep into each
//! side and some 70 N of normal force; deep box-box overlaps have
//! ill-defined normals, and once the held spoon turned a few degrees in the
//! pinch that force pushed it sideways out of the fingers mid-transfer.
//! Holding a set force keeps the overlap small and bounded: about 1 mm on the
//! spoon handle (the solver's contact stiffness grows with the body's mass,
//! so the 13.5 g cube takes about 2.5 mm).
//! The force (20 N, with friction 2 on the pads 40 N of grip per pad against
//! 0.25 N for the spoon and 0.42 N for the eggplant) is set by the eggplant:
//! its convex hull meets a pad in a small patch, and at 5 N the patch is too
//! small to stop it pivoting out of the pinch (18/24 canonical episodes held
//! at 5 N, 22/24 at 10 N, 24/24 at 20 N).

use std::collections::HashMap;

use glam::{DAffine3, DQuat, DVec3};
use rapier3d::prelude::*;

use crate::arm::{self, ArmSolid, FINGER_MAX, FINGER_MIN, Finger, LinkRef, PAD_HALF};
use crate::mesh::Primitive;
use crate::objects::ObjectModel;
use crate::tasks::PHYSICS_HZ;

/// Finger closing / opening speed, m/s.
pub const FINGER_SPEED: f64 = 0.06;
/// Closing speed once both pads touch, m/s: 20 micrometres a step, about a
/// newton of force per step on the stiffest contact.
pub const SQUEEZE_SPEED: f64 = 0.01;
/// Normal force the pads hold an object with, newtons.
pub const GRIP_FORCE: f64 = 20.0;
/// The fingers back off only above `GRIP_FORCE * (1 + GRIP_FORCE_BAND)`, so
/// they do not chatter around the set point.
pub const GRIP_FORCE_BAND: f64 = 0.5;
/// A contact point closer than this counts as touching, metres.
pub const TOUCH_DISTANCE: f32 = 1e-3;
/// Table top half extents; its top face is z = 0.
pub const TABLE_HALF: DVec3 = DVec3::new(0.45, 0.6, 0.02);
pub const TABLE_CENTER: DVec3 = DVec3::new(0.25, 0.0, -0.02);

const OBJECT_FRICTION: f32 = 1.0;
const PAD_FRICTION: f32 = 2.0;
const TABLE_FRICTION: f32 = 0.8;

/// Who owns a collider.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Owner {
    Table,
    Arm,
    Finger(Finger),
    /// Object index and part index.
    Object(usize, usize),
}

/// What the gripper is asked to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GripperCommand {
    Open,
    Close,
}

/// An object in the world.
#[derive(Debug, Clone)]
pub struct WorldObject {
    pub model: ObjectModel,
    pub body: RigidBodyHandle,
    pub colliders: Vec<ColliderHandle>,
}

/// The state of the arm that the physics follows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmFrames {
    /// Child-link frame of each of the 6 joints, robot frame.
    pub links: [DAffine3; 6],
    /// Finger joint positions (left, right), metres.
    pub fingers: [f64; 2],
}

/// The simulated world.
pub struct World {
    physics: PhysicsWorld,
    owners: HashMap<ColliderHandle, Owner>,
    arm_solids: Vec<ArmSolid>,
    arm_bodies: Vec<RigidBodyHandle>,
    pad_bodies: [RigidBodyHandle; 2],
    pad_colliders: [ColliderHandle; 2],
    pub objects: Vec<WorldObject>,
    frames: ArmFrames,
    command: GripperCommand,
    steps: u64,
}

// rapier re-exports its own glam (f32); the crate's geometry is glam f64.
// These convert at the boundary.
fn to_vector(v: DVec3) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

fn to_pose(rotation: DQuat, translation: DVec3) -> Pose {
    let q = rotation.normalize();
    let rotation = rapier3d::glamx::Quat::from_xyzw(q.x as f32, q.y as f32, q.z as f32, q.w as f32)
        .normalize();
    Pose::from_parts(to_vector(translation), rotation)
}

fn affine_to_pose(a: &DAffine3) -> Pose {
    let (_, rotation, translation) = a.to_scale_rotation_translation();
    to_pose(rotation, translation)
}

/// A collider of a primitive: boxes exactly, round shapes as the convex hull
/// of the rendered mesh.
fn collider_of(primitive: &Primitive) -> ColliderBuilder {
    match primitive {
        Primitive::Box { half } => {
            ColliderBuilder::cuboid(half.x as f32, half.y as f32, half.z as f32)
        }
        other => {
            let points: Vec<Vector> = other
                .mesh()
                .vertices
                .iter()
                .map(|v| to_vector(*v))
                .collect();
            ColliderBuilder::convex_hull(&points)
                .expect("the mesh of a round primitive has a non-degenerate hull")
        }
    }
}

impl World {
    /// A world with the table, the arm at `frames`, and `objects` at their poses.
    pub fn new(objects: Vec<(ObjectModel, DVec3, DQuat)>, frames: ArmFrames) -> World {
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -9.81);
        physics.integration_parameters.dt = (1.0 / PHYSICS_HZ) as f32;
        physics.integration_parameters.num_solver_iterations = 8;
        // Contact recycling keeps a manifold while the bodies move little;
        // the pads close 0.12 mm per step and must see fresh distances.
        physics.integration_parameters.contact_recycling = false;
        // Solve friction in the biased pass too. The squeeze of the
        // kinematic pads is a penetration, so its normal impulses come from
        // the biased (penetration-correcting) pass; rapier's default solves
        // friction only in the unbiased pass, and there the friction anchor
        // that keeps a pinched object from creeping is not applied. Measured
        // on the 24 spoon episodes with the force-limited grip: 14/24 held
        // with the default, 24/24 with friction in the biased pass. (The
        // default protects tall stacks from a lean mode; the tasks stack at
        // most one cube on another.)
        physics.integration_parameters.friction_in_bias_pass = true;
        // Stiffer contacts (3x rapier's 30 Hz default, like stiff rubber
        // pads): the grip force is reached with a shallower overlap.
        physics
            .integration_parameters
            .contact_softness
            .natural_frequency *= 3.0;
        let mut owners = HashMap::new();

        let table = physics
            .bodies
            .insert(RigidBodyBuilder::fixed().pose(to_pose(DQuat::IDENTITY, TABLE_CENTER)));
        let h = physics.colliders.insert_with_parent(
            ColliderBuilder::cuboid(
                TABLE_HALF.x as f32,
                TABLE_HALF.y as f32,
                TABLE_HALF.z as f32,
            )
            .friction(TABLE_FRICTION),
            table,
            &mut physics.bodies,
        );
        owners.insert(h, Owner::Table);

        let arm_solids = arm::link_solids();
        let mut arm_bodies = Vec::with_capacity(arm_solids.len());
        for solid in &arm_solids {
            let body = physics
                .bodies
                .insert(RigidBodyBuilder::kinematic_position_based());
            let h = physics.colliders.insert_with_parent(
                collider_of(&solid.primitive).position(to_pose(solid.rotation, solid.offset)),
                body,
                &mut physics.bodies,
            );
            owners.insert(h, Owner::Arm);
            arm_bodies.push(body);
        }
        let mut pad_bodies = Vec::new();
        let mut pad_colliders = Vec::new();
        for finger in Finger::BOTH {
            let body = physics
                .bodies
                .insert(RigidBodyBuilder::kinematic_position_based());
            let h = physics.colliders.insert_with_parent(
                ColliderBuilder::cuboid(PAD_HALF.x as f32, PAD_HALF.y as f32, PAD_HALF.z as f32)
                    .friction(PAD_FRICTION)
                    // Rubber pads: the pad's friction decides the grip.
                    .friction_combine_rule(CoefficientCombineRule::Max),
                body,
                &mut physics.bodies,
            );
            owners.insert(h, Owner::Finger(finger));
            pad_bodies.push(body);
            pad_colliders.push(h);
        }

        let mut world_objects = Vec::with_capacity(objects.len());
        for (index, (model, position, rotation)) in objects.into_iter().enumerate() {
            let body = physics.bodies.insert(
                RigidBodyBuilder::dynamic()
                    .pose(to_pose(rotation, position))
                    .ccd_enabled(true)
                    // A sleeping body keeps stale contacts with the kinematic
                    // pads moving into it; objects stay awake.
                    .can_sleep(false)
                    .linear_damping(0.1)
                    .angular_damping(0.5),
            );
            let mut colliders = Vec::with_capacity(model.parts.len());
            for (p, part) in model.parts.iter().enumerate() {
                let h = physics.colliders.insert_with_parent(
                    collider_of(&part.primitive)
                        .position(to_pose(part.rotation, part.offset))
                        .density(model.density as f32)
                        .friction(OBJECT_FRICTION),
                    body,
                    &mut physics.bodies,
                );
                owners.insert(h, Owner::Object(index, p));
                colliders.push(h);
            }
            world_objects.push(WorldObject {
                model,
                body,
                colliders,
            });
        }

        let mut world = World {
            physics,
            owners,
            arm_solids,
            arm_bodies,
            pad_bodies: [pad_bodies[0], pad_bodies[1]],
            pad_colliders: [pad_colliders[0], pad_colliders[1]],
            objects: world_objects,
            frames,
            command: GripperCommand::Open,
            steps: 0,
        };
        world.place_arm(true);
        world
    }

    /// Where the kinematic bodies should be after the next step.
    fn place_arm(&mut self, teleport: bool) {
        let frames = self.frames;
        for (solid, body) in self.arm_solids.iter().zip(&self.arm_bodies) {
            let frame = match solid.link {
                LinkRef::Base => DAffine3::IDENTITY,
                LinkRef::Joint(j) => frames.links[j],
            };
            let pose = affine_to_pose(&frame);
            let rb = &mut self.physics.bodies[*body];
            if teleport {
                rb.set_position(pose, true);
            }
            rb.set_next_kinematic_position(pose);
        }
        for finger in Finger::BOTH {
            let i = finger.index();
            let pose = affine_to_pose(&arm::pad_frame(&frames.links[5], finger, frames.fingers[i]));
            let rb = &mut self.physics.bodies[self.pad_bodies[i]];
            if teleport {
                rb.set_position(pose, true);
            }
            rb.set_next_kinematic_position(pose);
        }
    }

    /// Set the arm's link frames for the next physics step (the finger
    /// positions are the gripper controller's).
    pub fn set_arm_links(&mut self, links: [DAffine3; 6]) {
        self.frames.links = links;
    }

    pub fn set_gripper(&mut self, command: GripperCommand) {
        self.command = command;
    }

    pub fn gripper_command(&self) -> GripperCommand {
        self.command
    }

    pub fn frames(&self) -> &ArmFrames {
        &self.frames
    }

    pub fn arm_solids(&self) -> &[ArmSolid] {
        &self.arm_solids
    }

    /// Physics steps taken so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Advance one physics step (1/500 s).
    pub fn step(&mut self) {
        self.update_fingers();
        self.place_arm(false);
        self.physics.step();
        self.steps += 1;
    }

    /// The gripper controller: open fully, or close with a force limit. The
    /// two fingers are coupled, as the WidowX's single gripper servo drives
    /// both: they move together, so an object off the gripper's mid plane
    /// is pushed by the first pad until the second one meets it.
    fn update_fingers(&mut self) {
        let dt = 1.0 / PHYSICS_HZ;
        let closing_axis = self.frames.links[5].matrix3.y_axis;
        // Positive closes (the finger joint position shrinks).
        let closing = match self.command {
            GripperCommand::Open => -FINGER_SPEED * dt,
            GripperCommand::Close => {
                // The load the servo feels: the mean squeeze of the two pads.
                let force = Finger::BOTH
                    .map(|f| self.pad_force(f, closing_axis))
                    .iter()
                    .sum::<f64>()
                    / 2.0;
                if force > GRIP_FORCE * (1.0 + GRIP_FORCE_BAND) {
                    -SQUEEZE_SPEED * dt
                } else if force >= GRIP_FORCE {
                    0.0
                } else if Finger::BOTH
                    .iter()
                    .all(|&f| self.pad_pushes_object(f, closing_axis))
                {
                    SQUEEZE_SPEED * dt
                } else {
                    FINGER_SPEED * dt
                }
            }
        };
        let d = (self.frames.fingers[0] - closing).clamp(FINGER_MIN, FINGER_MAX);
        self.frames.fingers = [d, d];
    }

    /// The object contacts of a pad's inner face: the manifolds with an
    /// object whose normal lies along the closing axis.
    fn pad_face_manifolds(
        &self,
        finger: Finger,
        closing_axis: DVec3,
    ) -> impl Iterator<Item = &ContactManifold> {
        let pad = self.pad_colliders[finger.index()];
        let axis = to_vector(closing_axis);
        self.physics
            .narrow_phase
            .contact_pairs_with(pad)
            .filter(move |pair| {
                let other = if pair.collider1 == pad {
                    pair.collider2
                } else {
                    pair.collider1
                };
                matches!(self.owners.get(&other), Some(Owner::Object(..)))
            })
            .flat_map(|pair| pair.manifolds().iter())
            .filter(move |m| m.data.normal.dot(axis).abs() > 0.6)
    }

    /// Whether the pad's inner face is touching an object.
    fn pad_pushes_object(&self, finger: Finger, closing_axis: DVec3) -> bool {
        self.pad_face_manifolds(finger, closing_axis)
            .any(|m| m.points.iter().any(|p| p.dist <= 0.0))
    }

    /// The force along the closing axis with which the pad's inner face
    /// pressed on objects in the last step, newtons.
    fn pad_force(&self, finger: Finger, closing_axis: DVec3) -> f64 {
        let axis = to_vector(closing_axis);
        let impulse: f32 = self
            .pad_face_manifolds(finger, closing_axis)
            .map(|m| {
                m.data.normal.dot(axis).abs() * m.points.iter().map(|p| p.data.impulse).sum::<f32>()
            })
            .sum();
        f64::from(impulse.abs()) * PHYSICS_HZ
    }

    /// Whether two colliders have a contact point within [`TOUCH_DISTANCE`].
    fn touching(&self, a: ColliderHandle, b: ColliderHandle) -> bool {
        self.physics
            .narrow_phase
            .contact_pair(a, b)
            .is_some_and(|pair| {
                pair.manifolds()
                    .iter()
                    .any(|m| m.points.iter().any(|p| p.dist <= TOUCH_DISTANCE))
            })
    }

    /// Which fingers touch object `index`.
    pub fn fingers_touching(&self, index: usize) -> [bool; 2] {
        let object = &self.objects[index];
        Finger::BOTH.map(|f| {
            object
                .colliders
                .iter()
                .any(|&c| self.touching(self.pad_colliders[f.index()], c))
        })
    }

    /// Whether object `index` touches anything other than object `allowed`,
    /// the arm or the fingers.
    pub fn touches_other_than(&self, index: usize, allowed: usize) -> bool {
        self.objects[index].colliders.iter().any(|&c| {
            self.physics.narrow_phase.contact_pairs_with(c).any(|pair| {
                let other = if pair.collider1 == c {
                    pair.collider2
                } else {
                    pair.collider1
                };
                let exempt = match self.owners.get(&other) {
                    Some(Owner::Arm | Owner::Finger(_)) => true,
                    Some(Owner::Object(o, _)) => *o == allowed || *o == index,
                    _ => false,
                };
                !exempt
                    && pair
                        .manifolds()
                        .iter()
                        .any(|m| m.points.iter().any(|p| p.dist <= TOUCH_DISTANCE))
            })
        })
    }

    /// Centre of mass of object `index`, robot frame.
    pub fn center_of_mass(&self, index: usize) -> DVec3 {
        let c = self.physics.bodies[self.objects[index].body].center_of_mass();
        DVec3::new(f64::from(c.x), f64::from(c.y), f64::from(c.z))
    }

    /// Pose of object `index`: rotation and bounding-box centre.
    pub fn object_pose(&self, index: usize) -> (DQuat, DVec3) {
        let p = self.physics.bodies[self.objects[index].body].position();
        let (q, t) = (p.rotation, p.translation);
        (
            DQuat::from_xyzw(
                f64::from(q.x),
                f64::from(q.y),
                f64::from(q.z),
                f64::from(q.w),
            ),
            DVec3::new(f64::from(t.x), f64::from(t.y), f64::from(t.z)),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::ObjectKind;

    /// A gripper frame pointing down (tool x = -z) with closing axis y,
    /// end-effector point at `ee`.
    fn top_down(ee: DVec3, yaw: f64) -> DAffine3 {
        let rotation =
            DQuat::from_rotation_z(yaw) * DQuat::from_rotation_y(std::f64::consts::FRAC_PI_2);
        DAffine3::from_rotation_translation(
            rotation,
            ee - rotation * DVec3::new(arm::EE_OFFSET, 0.0, 0.0),
        )
    }

    /// Arm links parked far away, gripper at `gripper`.
    fn frames(gripper: DAffine3) -> ArmFrames {
        let away = DAffine3::from_translation(DVec3::new(-0.3, 0.0, 0.5));
        ArmFrames {
            links: [away, away, away, away, away, gripper],
            fingers: [FINGER_MAX, FINGER_MAX],
        }
    }

    const CENTRE: DVec3 = DVec3::new(0.3, 0.0, 0.0);

    fn settle(world: &mut World, steps: usize) {
        for _ in 0..steps {
            world.step();
        }
    }

    /// Close on the object with the pads 1.5 cm below its top, then lift 10 cm
    /// and move 10 cm sideways over 2 s; returns how far the object's centre
    /// ended from where a held object would be.
    fn grasp_and_lift(
        kind: ObjectKind,
        at: DVec3,
        grasp: DVec3,
        yaw: f64,
        gripper_yaw: f64,
    ) -> (f64, [bool; 2]) {
        let model = ObjectModel::of(kind);
        let half = model.half_extents();
        let start = DVec3::new(at.x, at.y, half.z + 0.0005);
        let gripper = top_down(grasp, gripper_yaw);
        let mut world = World::new(
            vec![(model, start, DQuat::from_rotation_z(yaw))],
            frames(gripper),
        );
        settle(&mut world, 100);
        let rest = world.object_pose(0).1;
        world.set_gripper(GripperCommand::Close);
        settle(&mut world, 300);
        let touching = world.fingers_touching(0);
        let raise = DVec3::new(0.0, 0.1, 0.1);
        for k in 1..=1000 {
            let s = k as f64 / 1000.0;
            world.set_arm_links(frames(DAffine3::from_translation(raise * s) * gripper).links);
            world.step();
        }
        let end = world.object_pose(0).1;
        ((end - (rest + raise)).length(), touching)
    }

    #[test]
    fn closing_on_the_cube_holds_while_lifting() {
        let (err, touching) = grasp_and_lift(
            ObjectKind::GreenCube,
            CENTRE,
            DVec3::new(0.3, 0.0, 0.015),
            0.0,
            0.0,
        );
        assert_eq!(touching, [true, true]);
        assert!(err < 0.005, "cube ended {err} m from the held position");
    }

    #[test]
    fn closing_on_the_spoon_handle_holds_while_lifting() {
        // Spoon along x: the handle's centre is 2.5 cm behind the spoon's centre.
        let (err, touching) = grasp_and_lift(
            ObjectKind::Spoon,
            CENTRE,
            DVec3::new(0.275, 0.0, 0.002),
            0.0,
            0.0,
        );
        assert_eq!(touching, [true, true]);
        assert!(err < 0.01, "spoon ended {err} m from the held position");
    }

    /// The same grasp with the spoon turned a quarter and the gripper with it.
    #[test]
    fn closing_on_a_turned_spoon_handle_holds_while_lifting() {
        let half_pi = std::f64::consts::FRAC_PI_2;
        let (err, touching) = grasp_and_lift(
            ObjectKind::Spoon,
            DVec3::new(0.382, -0.047, 0.0),
            DVec3::new(0.382, -0.022, 0.002),
            -half_pi,
            half_pi,
        );
        assert_eq!(touching, [true, true]);
        assert!(err < 0.01, "spoon ended {err} m from the held position");
    }

    /// Closed on the cube, the coupled fingers stop at the set force instead
    /// of running into their stop, and the pads barely overlap the cube.
    #[test]
    fn the_grip_holds_the_set_force() {
        let model = ObjectModel::of(ObjectKind::GreenCube);
        let start = DVec3::new(CENTRE.x, CENTRE.y, model.half_extents().z + 0.0005);
        let gripper = top_down(DVec3::new(CENTRE.x, CENTRE.y, 0.015), 0.0);
        let mut world = World::new(vec![(model, start, DQuat::IDENTITY)], frames(gripper));
        settle(&mut world, 100);
        world.set_gripper(GripperCommand::Close);
        settle(&mut world, 300);
        let axis = world.frames().links[5].matrix3.y_axis;
        let force: Vec<f64> = (0..10)
            .map(|_| {
                world.step();
                Finger::BOTH
                    .map(|f| world.pad_force(f, axis))
                    .iter()
                    .sum::<f64>()
                    / 2.0
            })
            .collect();
        let mean = force.iter().sum::<f64>() / force.len() as f64;
        assert!(
            (0.5 * GRIP_FORCE..=2.0 * GRIP_FORCE).contains(&mean),
            "mean pad force {mean} N over 10 steps ({force:?})"
        );
        let [left, right] = world.frames().fingers;
        assert_eq!(left, right);
        // The cube's faces are 15 mm from the mid plane: the pad faces press
        // into them by a few millimetres at most and stay well clear of the
        // closed stop (4 mm), where the former fixed squeeze could end.
        let face = left - arm::PAD_FACE_INSET;
        assert!(
            (0.011..0.015).contains(&face),
            "pad face at {face} m from the mid plane"
        );
    }

    #[test]
    fn closing_on_air_lifts_nothing() {
        let (err, touching) = grasp_and_lift(
            ObjectKind::GreenCube,
            CENTRE,
            DVec3::new(0.3, 0.06, 0.015),
            0.0,
            0.0,
        );
        assert_eq!(touching, [false, false]);
        assert!(err > 0.1, "the cube moved with an empty gripper ({err})");
    }

    /// Closing along the spoon's length (the wrong way) cannot take it: the
    /// spoon is longer than the open gripper.
    #[test]
    fn closing_across_the_wrong_axis_fails() {
        let (err, _) = grasp_and_lift(
            ObjectKind::Spoon,
            CENTRE,
            DVec3::new(0.3, 0.0, 0.004),
            std::f64::consts::FRAC_PI_2,
            0.0,
        );
        assert!(
            err > 0.1,
            "a spoon grasped end-on followed the gripper ({err})"
        );
    }

    #[test]
    fn objects_rest_on_the_table() {
        let model = ObjectModel::of(ObjectKind::YellowBasket);
        let half = model.half_extents();
        let mut world = World::new(
            vec![(model, DVec3::new(0.3, 0.0, half.z + 0.001), DQuat::IDENTITY)],
            frames(top_down(DVec3::new(0.0, 0.0, 0.4), 0.0)),
        );
        settle(&mut world, 500);
        let z = world.object_pose(0).1.z;
        assert!((z - half.z).abs() < 0.002, "basket centre at {z}");
        assert!(world.touches_other_than(0, usize::MAX));
    }
}
