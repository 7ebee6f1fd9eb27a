//! The geometry wrapper on the boundary types of `pvla-interface`: what a
//! runner (or an oracle) computes from an [`Observation`] before it calls an
//! executor, so that every planner executor gets the same typed values.
//!
//! - [`camera_of`] and [`PosedCamera::from_model`] / [`PosedCamera::to_model`]:
//!   a [`CameraModel`] as intrinsics plus T_r<-c and back.
//! - [`grasp_from_observation`]: the PICK grasp from the depth image
//!   ([`compute_grasp`]), as the boundary's [`GraspPose`].
//! - [`place_from_observation`]: a PLACE point moved by a [`PlaceRefinement`]:
//!   to the centre of a small block's top
//!   ([`compact_top_centre`](crate::compact_top_centre)) or the middle of a
//!   container's or a plate's footprint, at its top
//!   ([`footprint_top_centre`](crate::footprint_top_centre)).
//! - [`collision_from_observation`]: obstacle boxes built from the depth
//!   image ([`obstacles_from_depth`]), as the boundary's [`SceneBox`]es.
//!
//! Each rescales the given camera to the depth image's size with the one
//! rule of [`PinholeCamera::rescaled`].

use glam::DVec3;
use pvla_interface::{CameraModel, GraspPose, GraspSource, Heatmap, Observation, SceneBox};

use crate::error::{GeometryError, Result};
use crate::grasp::{GraspHeatmap, GraspOptions, GraspTarget, compute_grasp};
use crate::obstacles::{ObstacleOptions, obstacles_from_depth};
use crate::{DepthView, NormalizedPoint, PinholeCamera, PosedCamera, RigidTransform};

/// The intrinsics and the pose (T_r<-c) of a boundary camera model.
pub fn camera_of(model: &CameraModel) -> Result<(PinholeCamera, RigidTransform)> {
    let posed = PosedCamera::from_model(model)?;
    Ok((posed.intrinsics, posed.robot_from_camera))
}

impl PosedCamera {
    /// A boundary camera model as a placed camera; a bad intrinsic or a
    /// degenerate rotation is an error naming the field.
    pub fn from_model(model: &CameraModel) -> Result<Self> {
        let intrinsics = PinholeCamera::new(
            model.width,
            model.height,
            model.fx,
            model.fy,
            model.cx,
            model.cy,
        )?;
        let robot_from_camera = RigidTransform::from_quat_xyzw(
            DVec3::from_array(model.robot_from_camera_translation),
            model.robot_from_camera_rotation_xyzw,
        )?;
        Ok(Self {
            intrinsics,
            robot_from_camera,
        })
    }

    /// The boundary camera model an observation carries.
    pub fn to_model(&self) -> CameraModel {
        let k = &self.intrinsics;
        CameraModel {
            width: k.width(),
            height: k.height(),
            fx: k.fx(),
            fy: k.fy(),
            cx: k.cx(),
            cy: k.cy(),
            robot_from_camera_translation: self.robot_from_camera.translation().to_array(),
            robot_from_camera_rotation_xyzw: self.robot_from_camera.to_quat_xyzw(),
        }
    }
}

/// The observation's depth as a view, with `camera` at its size.
fn depth_and_camera<'a>(
    observation: &'a Observation,
    camera: &PinholeCamera,
) -> Result<(DepthView<'a>, PinholeCamera)> {
    let depth = observation
        .depth
        .as_ref()
        .ok_or(GeometryError::NoDepthImage)?;
    let view = DepthView::metres(depth.width, depth.height, &depth.data)?;
    let camera = if (camera.width(), camera.height()) == (depth.width, depth.height) {
        *camera
    } else {
        camera.rescaled(depth.width, depth.height)?
    };
    Ok((view, camera))
}

/// The grasp at normalized image `point` (weighted by the OFG `heatmap`
/// when there is one) from the observation's depth image.
pub fn grasp_from_observation(
    observation: &Observation,
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    point: [f64; 2],
    heatmap: Option<&Heatmap>,
    options: &GraspOptions,
) -> Result<GraspPose> {
    let (view, camera) = depth_and_camera(observation, camera)?;
    let mut target = GraspTarget::new(NormalizedPoint::new(point[0], point[1])?);
    if let Some(h) = heatmap {
        let side = |v: usize| u32::try_from(v).unwrap_or(u32::MAX);
        target = target.with_heatmap(GraspHeatmap::new(&h.data, side(h.width), side(h.height))?);
    }
    let g = compute_grasp(&view, &camera, robot_from_camera, &target, options)?;
    Ok(GraspPose {
        position: g.position.to_array(),
        closing_axis: g.closing_axis.to_array(),
        yaw: g.yaw_rad,
        object_width_m: g.object_width_m,
        opening_m: g.opening_m,
        support_z: g.support_z_m,
        surface_z: g.top_z_m,
        source: GraspSource::Perception,
        object_centre: g.footprint_centre.map(|c| c.to_array()),
    })
}

/// A PLACE point refined on a depth image (a slot's `lift` past the
/// point itself):
/// [`compact_top_centre`](crate::compact_top_centre) (the middle of a
/// block's top) or [`footprint_top_centre`](crate::footprint_top_centre)
/// (the middle of a basket or a plate, at its top); `None` where the point
/// stays.
pub type PlaceRefinement = fn(
    &DepthView<'_>,
    &PinholeCamera,
    &RigidTransform,
    NormalizedPoint,
    &GraspOptions,
) -> Result<Option<DVec3>>;

/// `refine` at normalized image `point` on the observation's depth image,
/// with `camera` rescaled to it.
pub fn place_from_observation(
    refine: PlaceRefinement,
    observation: &Observation,
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    point: [f64; 2],
    options: &GraspOptions,
) -> Result<Option<[f64; 3]>> {
    let (view, camera) = depth_and_camera(observation, camera)?;
    let point = NormalizedPoint::new(point[0], point[1])?;
    Ok(refine(&view, &camera, robot_from_camera, point, options)?.map(|c| c.to_array()))
}

/// Highest point (robot frame, metres) [`tabletop_obstacle_options`] keeps.
pub const TABLETOP_MAX_Z: f64 = 0.12;

/// Obstacle options for a tabletop under an arm: the default crop, cut at
/// [`TABLETOP_MAX_Z`] so that the arm hovering over the table is not taken
/// for an obstacle under it, nor merged with the objects below it (the
/// planner still self-filters what remains of the robot).
pub fn tabletop_obstacle_options() -> Result<ObstacleOptions> {
    let max_z = TABLETOP_MAX_Z;
    let default = ObstacleOptions::default();
    let (min, max) = (default.crop.min(), default.crop.max());
    Ok(ObstacleOptions {
        crop: crate::obstacles::WorkspaceCrop::new(min, DVec3::new(max.x, max.y, max_z))?,
        ..default
    })
}

/// Obstacle boxes from the observation's depth image: the support first,
/// then one box per object cluster.
pub fn collision_from_observation(
    observation: &Observation,
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    options: &ObstacleOptions,
) -> Result<Vec<SceneBox>> {
    let (view, camera) = depth_and_camera(observation, camera)?;
    let world = obstacles_from_depth(&view, &camera, robot_from_camera, options)?;
    Ok(std::iter::once(&world.support)
        .chain(&world.objects)
        .map(|b| {
            let q = b.rotation;
            SceneBox {
                name: b.name.clone(),
                center: b.center.to_array(),
                half_extents: b.half_extents.to_array(),
                orientation_xyzw: [q.x, q.y, q.z, q.w],
            }
        })
        .collect())
}
