//! Geometry between image space and the robot frame.
//!
//! Conventions (see `ARCHITECTURE.md`): normalized image coordinates are
//! (x, y) in \[0, 1\]^2, x right, y down; pixel (u, v) = ((W-1)x, (H-1)y), with
//! integer pixel coordinates at pixel centres. Camera frame is OpenCV
//! (x right, y down, z forward); robot frame is right-handed, metres, z up,
//! origin at `base_link`. Depth is z-depth along the optical axis.
//!
//! - [`pixel`] maps [`NormalizedPoint`] <-> [`PixelPoint`] and finds a [`HeatmapPeak`].
//! - [`camera`] holds [`PinholeCamera`], [`PosedCamera`], [`FieldOfView`] and
//!   [`CameraPreset`].
//! - [`depth`] reads a [`DepthView`] under a [`DepthPolicy`] ([`DepthLookup`] + [`DepthRange`]).
//! - [`transform`] holds [`RigidTransform`].
//! - [`lift`](mod@lift) holds [`lift()`], [`lift_pixel`] and [`lift_depth_image`].
//! - [`calibration`] estimates T_r<-c from point correspondences.
//! - [`grasp`] computes a top-down parallel-jaw [`GraspPose`] from a depth
//!   image and a PICK point ([`compute_grasp`]): support plane, object
//!   segment, local axis, width and height; [`compact_top_centre`] finds the
//!   middle of a small block's top under a PLACE point,
//!   [`footprint_top_centre`] the middle of a basket or a plate.
//! - [`boundary`] applies the grasp and the obstacles to the boundary types
//!   of `pvla-interface` (an `Observation` in, a `GraspPose` or `SceneBox`es out).
//! - `strategies` (feature `proptest`) has proptest strategies for all of these.

pub mod boundary;
pub mod calibration;
pub mod camera;
pub mod depth;
pub mod error;
pub mod grasp;
pub mod held;
pub mod lift;
pub mod obstacles;
pub mod pixel;
pub mod transform;

#[cfg(feature = "proptest")]
pub mod strategies;

/// The glam version this crate's types use, for callers that build them.
pub use glam;

pub use calibration::{Calibration, PointCorrespondence, calibrate_robot_from_camera};
pub use camera::{CAMERA_PRESET_NAMES, CameraPreset, FieldOfView, PinholeCamera, PosedCamera};
pub use depth::{DepthLookup, DepthPolicy, DepthRange, DepthSample, DepthSource, DepthView};
pub use error::{GeometryError, InvalidDepthReason, Result};
pub use grasp::{
    GraspHeatmap, GraspOptions, GraspPose, GraspTarget, MAX_SUPPORT_TILT_RAD, compact_top_centre,
    compute_grasp, footprint_top_centre,
};
pub use held::{
    FINGER_BELOW_TOOL_M, FINGER_CLEARANCE_M, FINGER_HALF_WIDTH_M, HELD_ABOVE_TOOL_M, HeldObject,
    HeldOptions, HeldRegion, held_object_centre,
};
pub use lift::{
    LiftedPoint, PointCloud, lift, lift_depth_image, lift_depth_image_into, lift_pixel,
};
pub use obstacles::{
    DepthObstacles, ObstacleBox, ObstacleOptions, WorkspaceCrop, obstacles_from_depth,
};
pub use pixel::{HeatmapPeak, NormalizedPoint, PixelPoint};
pub use transform::RigidTransform;

/// Runs the README's examples as doctests, so the documentation cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
