//! The plugin C ABIs: the `#[repr(C)]` mirror of `include/pvla_executor.h`
//! (executor ABI version 2) and `include/pvla_world.h` (world ABI version 1).
//!
//! An executor plugin is a shared library exporting two functions:
//!
//! ```c
//! uint32_t pvla_executor_abi_version(void);              /* read first */
//! const PvlaExecutorVtable *pvla_executor_vtable(void);   /* then this  */
//! ```
//!
//! and a world plugin the same pair named `pvla_world_*`. One library may
//! export both.
//!
//! Slot targets, grasps and images cross as plain data ([`PvlaSlotTarget`],
//! [`PvlaGraspPose`], [`PvlaObservationView`], [`PvlaObservationOut`]);
//! everything that is expected to grow (config, robot state, collision world,
//! descriptions, episodes, commands, reports) crosses as NUL-terminated UTF-8
//! JSON, the serde JSON of the `pvla_interface` types, so a new optional
//! field never breaks the ABI. The layout of every struct here is checked
//! against the headers by `tests/header.rs`, which compiles a C file against
//! them with the system compiler.

use std::collections::BTreeMap;
use std::ffi::{c_char, c_void};

use pvla_interface::{CameraModel, GeometryKind, GraspSource, RobotState};
use serde::{Deserialize, Serialize};

/// Version of the executor ABI. A host refuses a plugin reporting any other
/// value. Bumped on any change to a struct layout, a function signature, a
/// status code or the meaning of a field.
pub const PVLA_EXECUTOR_ABI_VERSION: u32 = 3;
/// Version of the world ABI, with the same rules.
pub const PVLA_WORLD_ABI_VERSION: u32 = 1;

/// Name of the exported executor version function.
pub const ABI_VERSION_SYMBOL: &str = "pvla_executor_abi_version";
/// Name of the exported executor vtable function.
pub const VTABLE_SYMBOL: &str = "pvla_executor_vtable";
/// Name of the exported world version function.
pub const WORLD_ABI_VERSION_SYMBOL: &str = "pvla_world_abi_version";
/// Name of the exported world vtable function.
pub const WORLD_VTABLE_SYMBOL: &str = "pvla_world_vtable";

/// The call succeeded; `*out` holds the result JSON (or is untouched for
/// `create`, whose result is the handle).
pub const PVLA_STATUS_OK: i32 = 0;
/// The config was rejected; `*out` holds the message.
pub const PVLA_STATUS_INVALID_CONFIG: i32 = 1;
/// The request (episode, command, aid not offered) was rejected; `*out`
/// holds the message.
pub const PVLA_STATUS_INVALID_REQUEST: i32 = 2;
/// The call failed for another reason; `*out` holds the message.
pub const PVLA_STATUS_INTERNAL: i32 = 3;

/// `PvlaSlotTarget::kind` for a point head.
pub const PVLA_KIND_POINT: u32 = 0;
/// `PvlaSlotTarget::kind` for a heatmap head (OFG); the heatmap fields are set.
pub const PVLA_KIND_HEATMAP: u32 = 1;
/// `PvlaSlotTarget::kind` for a trajectory head (VTG); the trajectory fields are set.
pub const PVLA_KIND_TRAJECTORY: u32 = 2;

/// `PvlaGraspPose::source`: computed from perception.
pub const PVLA_GRASP_PERCEPTION: u32 = 0;
/// `PvlaGraspPose::source`: read from the simulator (a debugging aid).
pub const PVLA_GRASP_SIMULATOR: u32 = 1;

/// The ABI code of a geometry kind.
pub fn kind_code(kind: GeometryKind) -> u32 {
    match kind {
        GeometryKind::Point => PVLA_KIND_POINT,
        GeometryKind::Heatmap => PVLA_KIND_HEATMAP,
        GeometryKind::Trajectory => PVLA_KIND_TRAJECTORY,
    }
}

/// The geometry kind of an ABI code, `None` for a code this version does not define.
pub fn kind_from_code(code: u32) -> Option<GeometryKind> {
    match code {
        PVLA_KIND_POINT => Some(GeometryKind::Point),
        PVLA_KIND_HEATMAP => Some(GeometryKind::Heatmap),
        PVLA_KIND_TRAJECTORY => Some(GeometryKind::Trajectory),
        _ => None,
    }
}

/// The ABI code of a grasp source.
pub fn grasp_source_code(source: GraspSource) -> u32 {
    match source {
        GraspSource::Perception => PVLA_GRASP_PERCEPTION,
        GraspSource::Simulator => PVLA_GRASP_SIMULATOR,
    }
}

/// The grasp source of an ABI code, `None` for a code this version does not define.
pub fn grasp_source_from_code(code: u32) -> Option<GraspSource> {
    match code {
        PVLA_GRASP_PERCEPTION => Some(GraspSource::Perception),
        PVLA_GRASP_SIMULATOR => Some(GraspSource::Simulator),
        _ => None,
    }
}

/// A parallel-jaw grasp in the robot frame (`pvla_interface::GraspPose`).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct PvlaGraspPose {
    /// The pinch point, robot frame, metres.
    pub position: [f64; 3],
    /// Unit horizontal axis along which the jaws close: (-sin yaw, cos yaw, 0).
    pub closing_axis: [f64; 3],
    /// Gripper yaw about z, radians, in (-pi/2, pi/2].
    pub yaw: f64,
    /// The object's width across the jaws, metres.
    pub object_width_m: f64,
    /// How far to open the jaws before closing, metres.
    pub opening_m: f64,
    /// Height of the surface the object rests on, metres.
    pub support_z: f64,
    /// Height of the object's top near the pinch point, metres.
    pub surface_z: f64,
    /// `PVLA_GRASP_*`.
    pub source: u32,
    /// 1 when `object_centre` is set, else 0.
    pub has_object_centre: u32,
    /// The held object's footprint centre (x, y), metres: the release puts
    /// it, not the pinch, over the PLACE point.
    pub object_centre: [f64; 2],
}

/// One slot's target in the robot frame. Every pointer is owned by the host
/// and valid only for the duration of the `execute` call that received it.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct PvlaSlotTarget {
    /// Slot name, NUL-terminated UTF-8 (e.g. `"pick"`).
    pub slot: *const c_char,
    /// Name of the head that produced the target, NUL-terminated UTF-8.
    pub head: *const c_char,
    /// `PVLA_KIND_*`: the geometry kind the head emitted.
    pub kind: u32,
    /// 1 when `orientation_xyzw` holds an orientation, 0 otherwise.
    pub has_orientation: u32,
    /// Robot frame (`base_link`), metres.
    pub position: [f64; 3],
    /// Unit quaternion xyzw, robot frame; meaningful only when `has_orientation == 1`.
    pub orientation_xyzw: [f64; 4],
    /// Normalized image point (x right, y down) in [0,1]^2.
    pub image_point: [f64; 2],
    /// Row-major `heatmap_height * heatmap_width` logits, or NULL.
    pub heatmap: *const f32,
    pub heatmap_height: usize,
    pub heatmap_width: usize,
    /// `trajectory_len` normalized (x, y) waypoints, interleaved (so
    /// `2 * trajectory_len` doubles), or NULL.
    pub trajectory: *const f64,
    pub trajectory_len: usize,
    /// 1 when `grasp` holds a grasp (the slot is described with `grasp = true`), else 0.
    pub has_grasp: u32,
    /// Meaningful only when `has_grasp == 1`.
    pub grasp: PvlaGraspPose,
}

/// An observation handed to an executor. Owned by the host, valid for the
/// duration of the call.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct PvlaObservationView {
    /// `width * height * 3` bytes, row-major RGB.
    pub rgb: *const u8,
    pub width: u32,
    pub height: u32,
    /// `depth_width * depth_height` floats, metres, row-major; or NULL.
    pub depth: *const f32,
    pub depth_width: u32,
    pub depth_height: u32,
    /// [`ObservationMeta`] JSON: the observation without `rgb` and `depth`.
    pub meta_json: *const c_char,
}

/// One `execute` call. Owned by the host, valid for the duration of the call.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct PvlaExecuteRequest {
    /// 0 on the first call of an episode, then one more per call.
    pub step: u32,
    /// `target_count` targets, in the contract's slot order.
    pub targets: *const PvlaSlotTarget,
    pub target_count: usize,
    /// `RobotState` JSON, NUL-terminated UTF-8.
    pub robot_json: *const c_char,
    /// `CollisionWorld` JSON, NUL-terminated UTF-8.
    pub collision_json: *const c_char,
    /// The observation, or NULL when the request carries none.
    pub observation: *const PvlaObservationView,
}

/// An observation returned by a world. `rgb` and `depth` point into buffers
/// the world owns, valid until the next call on the same handle;
/// `meta_json` is a string the host releases with `free_string`.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct PvlaObservationOut {
    pub rgb: *const u8,
    pub width: u32,
    pub height: u32,
    /// Or NULL when the world has no depth.
    pub depth: *const f32,
    pub depth_width: u32,
    pub depth_height: u32,
    /// [`ObservationMeta`] JSON.
    pub meta_json: *mut c_char,
}

impl PvlaObservationOut {
    /// All NULL and zero: what the host passes in.
    pub const fn empty() -> Self {
        PvlaObservationOut {
            rgb: std::ptr::null(),
            width: 0,
            height: 0,
            depth: std::ptr::null(),
            depth_width: 0,
            depth_height: 0,
            meta_json: std::ptr::null_mut(),
        }
    }
}

/// What `meta_json` holds: a `pvla_interface::Observation` without its
/// images, which cross as buffers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObservationMeta {
    pub camera: CameraModel,
    pub robot: RobotState,
    pub instruction: String,
    #[serde(default)]
    pub fields: BTreeMap<String, String>,
}

/// `create(config_json, &handle, &error)`: on `PVLA_STATUS_OK` sets the handle;
/// otherwise sets `*error` to a plugin-allocated message.
pub type CreateFn = unsafe extern "C" fn(
    config_json: *const c_char,
    handle_out: *mut *mut c_void,
    error_out: *mut *mut c_char,
) -> i32;
/// `describe(handle, &out)`: the description JSON, or an error message.
pub type DescribeFn = unsafe extern "C" fn(handle: *mut c_void, out: *mut *mut c_char) -> i32;
/// `reset(executor, episode_json, &out)`: `{}` (any JSON object), or an error message.
pub type ResetFn = unsafe extern "C" fn(
    executor: *mut c_void,
    episode_json: *const c_char,
    out: *mut *mut c_char,
) -> i32;
/// `execute(executor, request, &out)`: `ExecuteStep` JSON, or an error message.
pub type ExecuteFn = unsafe extern "C" fn(
    executor: *mut c_void,
    request: *const PvlaExecuteRequest,
    out: *mut *mut c_char,
) -> i32;
/// `destroy(handle)`: releases a handle returned by `create`.
pub type DestroyFn = unsafe extern "C" fn(handle: *mut c_void);
/// `free_string(s)`: releases a string the plugin returned through an `out`
/// parameter. NULL is allowed and ignored.
pub type FreeStringFn = unsafe extern "C" fn(s: *mut c_char);

/// The functions of an executor plugin. Returned by `pvla_executor_vtable()`,
/// it must stay valid for as long as the library is loaded (a `static` in
/// practice). A NULL entry makes the host refuse the plugin.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct PvlaExecutorVtable {
    pub create: Option<CreateFn>,
    pub describe: Option<DescribeFn>,
    pub reset: Option<ResetFn>,
    pub execute: Option<ExecuteFn>,
    pub destroy: Option<DestroyFn>,
    pub free_string: Option<FreeStringFn>,
}

/// `reset(world, episode_json, &obs, &error)`: fills `obs` on OK, else sets `*error`.
pub type WorldResetFn = unsafe extern "C" fn(
    world: *mut c_void,
    episode_json: *const c_char,
    observation: *mut PvlaObservationOut,
    error_out: *mut *mut c_char,
) -> i32;
/// `observe(world, &obs, &error)`: fills `obs` on OK, else sets `*error`.
pub type WorldObserveFn = unsafe extern "C" fn(
    world: *mut c_void,
    observation: *mut PvlaObservationOut,
    error_out: *mut *mut c_char,
) -> i32;
/// `apply(world, command_json, &out)`: `ApplyReport` JSON, or an error message.
pub type WorldApplyFn = unsafe extern "C" fn(
    world: *mut c_void,
    command_json: *const c_char,
    out: *mut *mut c_char,
) -> i32;
/// `evaluate(world, &out)` and `collision_boxes(world, &out)`: JSON, or an error message.
pub type WorldQueryFn = unsafe extern "C" fn(world: *mut c_void, out: *mut *mut c_char) -> i32;
/// `grasp_hint(world, pick, &out)`: `GraspPose` JSON, or an error message.
pub type WorldGraspHintFn =
    unsafe extern "C" fn(world: *mut c_void, pick: *const f64, out: *mut *mut c_char) -> i32;

/// The functions of a world plugin, returned by `pvla_world_vtable()`; the
/// same rules as [`PvlaExecutorVtable`].
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct PvlaWorldVtable {
    pub create: Option<CreateFn>,
    pub describe: Option<DescribeFn>,
    pub reset: Option<WorldResetFn>,
    pub observe: Option<WorldObserveFn>,
    pub apply: Option<WorldApplyFn>,
    pub evaluate: Option<WorldQueryFn>,
    pub collision_boxes: Option<WorldQueryFn>,
    pub grasp_hint: Option<WorldGraspHintFn>,
    pub destroy: Option<DestroyFn>,
    pub free_string: Option<FreeStringFn>,
}

/// Signature of `pvla_executor_abi_version` and `pvla_world_abi_version`.
pub type AbiVersionFn = unsafe extern "C" fn() -> u32;
/// Signature of `pvla_executor_vtable`.
pub type VtableFn = unsafe extern "C" fn() -> *const PvlaExecutorVtable;
/// Signature of `pvla_world_vtable`.
pub type WorldVtableFn = unsafe extern "C" fn() -> *const PvlaWorldVtable;
