//! The executor plugin C ABI: the `#[repr(C)]` mirror of
//! `include/pvla_executor.h`.
//!
//! A plugin is a shared library exporting two functions:
//!
//! ```c
//! uint32_t pvla_executor_abi_version(void);              /* read first */
//! const PvlaExecutorVtable *pvla_executor_vtable(void);   /* then this  */
//! ```
//!
//! Targets cross as plain data ([`PvlaSlotTarget`]); everything that is
//! expected to grow (config, robot state, scene, description, episode,
//! outcome) crosses as NUL-terminated UTF-8 JSON, the serde JSON of the
//! `pvla_contracts::execution` types, so a new optional field never breaks
//! the ABI. The layout of every struct here is checked against the header by
//! `tests/header.rs`, which compiles a C file against the header with the
//! system compiler.

use std::ffi::{c_char, c_void};

use pvla_contracts::GeometryKind;

/// Version of this ABI. A host refuses a plugin reporting any other value.
/// Bumped on any change to a struct layout, a function signature, a status
/// code or the meaning of a field.
pub const PVLA_EXECUTOR_ABI_VERSION: u32 = 1;

/// Name of the exported version function.
pub const ABI_VERSION_SYMBOL: &str = "pvla_executor_abi_version";
/// Name of the exported vtable function.
pub const VTABLE_SYMBOL: &str = "pvla_executor_vtable";

/// The call succeeded; `*out` holds the result JSON (or is untouched for
/// `create`, whose result is the handle).
pub const PVLA_STATUS_OK: i32 = 0;
/// The config was rejected; `*out` holds the message.
pub const PVLA_STATUS_INVALID_CONFIG: i32 = 1;
/// The request (or episode) was rejected; `*out` holds the message.
pub const PVLA_STATUS_INVALID_REQUEST: i32 = 2;
/// The executor failed for another reason; `*out` holds the message.
pub const PVLA_STATUS_INTERNAL: i32 = 3;

/// `PvlaSlotTarget::kind` for a point head.
pub const PVLA_KIND_POINT: u32 = 0;
/// `PvlaSlotTarget::kind` for a heatmap head (OFG); the heatmap fields are set.
pub const PVLA_KIND_HEATMAP: u32 = 1;
/// `PvlaSlotTarget::kind` for a trajectory head (VTG); the trajectory fields are set.
pub const PVLA_KIND_TRAJECTORY: u32 = 2;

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
    /// `trajectory_len` normalized (x, y) waypoints, interleaved, or NULL.
    pub trajectory: *const f64,
    pub trajectory_len: usize,
}

/// One `execute` call. Owned by the host, valid for the duration of the call.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct PvlaExecuteRequest {
    /// `target_count` targets, in the contract's slot order.
    pub targets: *const PvlaSlotTarget,
    pub target_count: usize,
    /// `RobotState` JSON, NUL-terminated UTF-8.
    pub robot_json: *const c_char,
    /// `Scene` JSON, NUL-terminated UTF-8.
    pub scene_json: *const c_char,
}

/// `create(config_json, &executor, &error)`: on `PVLA_STATUS_OK` sets the handle;
/// otherwise sets `*error` to a plugin-allocated message.
pub type CreateFn = unsafe extern "C" fn(
    config_json: *const c_char,
    executor_out: *mut *mut c_void,
    error_out: *mut *mut c_char,
) -> i32;
/// `describe(executor, &out)`: `ExecutorDescription` JSON, or an error message.
pub type DescribeFn = unsafe extern "C" fn(executor: *mut c_void, out: *mut *mut c_char) -> i32;
/// `reset(executor, episode_json, &out)`: `EpisodeStart` JSON, or an error message.
pub type ResetFn = unsafe extern "C" fn(
    executor: *mut c_void,
    episode_json: *const c_char,
    out: *mut *mut c_char,
) -> i32;
/// `execute(executor, request, &out)`: `ExecuteOutcome` JSON, or an error message.
pub type ExecuteFn = unsafe extern "C" fn(
    executor: *mut c_void,
    request: *const PvlaExecuteRequest,
    out: *mut *mut c_char,
) -> i32;
/// `destroy(executor)`: releases a handle returned by `create`.
pub type DestroyFn = unsafe extern "C" fn(executor: *mut c_void);
/// `free_string(s)`: releases a string the plugin returned through an `out`
/// parameter. NULL is allowed and ignored.
pub type FreeStringFn = unsafe extern "C" fn(s: *mut c_char);

/// The functions of a plugin. Returned by `pvla_executor_vtable()`, it must
/// stay valid for as long as the library is loaded (a `static` in practice).
/// A NULL entry makes the host refuse the plugin.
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

/// Signature of `pvla_executor_abi_version`.
pub type AbiVersionFn = unsafe extern "C" fn() -> u32;
/// Signature of `pvla_executor_vtable`.
pub type VtableFn = unsafe extern "C" fn() -> *const PvlaExecutorVtable;
