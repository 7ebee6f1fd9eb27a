//! The executor half of the SDK: [`executor_vtable`] and the C -> Rust
//! request conversion.

use std::ffi::{c_char, c_void};
use std::slice;

use pvla_interface::{
    CollisionWorld, DepthImage, EpisodeSpec, ExecuteRequest, GraspPose, Heatmap, Observation,
    RgbImage, RobotState, SlotTarget,
};

use super::{encode, encode_description, host_json, host_str, internal, report, with_instance};
use pvla_execution::abi::{
    self, ObservationMeta, PvlaExecuteRequest, PvlaExecutorVtable, PvlaGraspPose,
    PvlaObservationView, PvlaSlotTarget,
};
use pvla_execution::{ExecutionError, Executor, FromConfig, validate_request, validate_step};

/// The vtable of `T`'s executor plugin; used by [`crate::export_executor!`].
pub const fn executor_vtable<T: Executor + FromConfig>() -> PvlaExecutorVtable {
    PvlaExecutorVtable {
        create: Some(create::<T>),
        describe: Some(describe::<T>),
        reset: Some(reset::<T>),
        execute: Some(execute::<T>),
        destroy: Some(destroy::<T>),
        free_string: Some(super::free_string),
    }
}

unsafe extern "C" fn create<T: Executor + FromConfig>(
    config_json: *const c_char,
    executor_out: *mut *mut c_void,
    error_out: *mut *mut c_char,
) -> i32 {
    // SAFETY: the host's pointers.
    unsafe { super::create::<T, ()>(config_json, executor_out, error_out) }
}

unsafe extern "C" fn destroy<T: Executor>(executor: *mut c_void) {
    // SAFETY: a handle from `create::<T>`, destroyed once.
    unsafe { super::destroy::<T, ()>(executor) }
}

unsafe extern "C" fn describe<T: Executor>(executor: *mut c_void, out: *mut *mut c_char) -> i32 {
    // SAFETY: the host passes a live handle of this plugin.
    let result = unsafe {
        with_instance::<T, (), _>(executor, "describe", |e, _| {
            encode_description(&e.describe())
        })
    };
    // SAFETY: the host's out pointer.
    unsafe { report(out, result) }
}

unsafe extern "C" fn reset<T: Executor>(
    executor: *mut c_void,
    episode_json: *const c_char,
    out: *mut *mut c_char,
) -> i32 {
    // SAFETY: the host passes a live handle and a NUL-terminated episode.
    let result = unsafe {
        with_instance::<T, (), _>(executor, "reset", |e, _| {
            let episode: EpisodeSpec = host_json(episode_json, "episode_json", "an EpisodeSpec")?;
            e.reset(&episode)?;
            Ok("{}".to_string())
        })
    };
    // SAFETY: the host's out pointer.
    unsafe { report(out, result) }
}

unsafe extern "C" fn execute<T: Executor>(
    executor: *mut c_void,
    request: *const PvlaExecuteRequest,
    out: *mut *mut c_char,
) -> i32 {
    // SAFETY: the host passes a live handle and a request valid for the call.
    let result = unsafe {
        with_instance::<T, (), _>(executor, "execute", |e, _| {
            let request = request_from_c(request)?;
            validate_request(&request)?;
            let step = e.execute(&request)?;
            validate_step(&step)
                .map_err(|err| internal::<T>(format!("the executor returned an {err}")))?;
            encode(&step)
        })
    };
    // SAFETY: the host's out pointer.
    unsafe { report(out, result) }
}

/// Copies a C request into an [`ExecuteRequest`], refusing malformed ones
/// (NULL where data is due, unknown kind codes, invalid flags).
///
/// # Safety
/// `request` must be NULL or point to a request whose pointers are valid as
/// the header describes, for the duration of the call.
pub(crate) unsafe fn request_from_c(
    request: *const PvlaExecuteRequest,
) -> Result<ExecuteRequest, ExecutionError> {
    let invalid = ExecutionError::InvalidRequest;
    // SAFETY: the caller's contract.
    let Some(request) = (unsafe { request.as_ref() }) else {
        return Err(invalid("request is NULL".into()));
    };
    let targets: &[PvlaSlotTarget] = match (request.targets.is_null(), request.target_count) {
        (_, 0) => &[],
        (true, n) => return Err(invalid(format!("targets is NULL but target_count is {n}"))),
        // SAFETY: the host passes `target_count` targets.
        (false, n) => unsafe { slice::from_raw_parts(request.targets, n) },
    };
    let targets = targets
        .iter()
        .enumerate()
        // SAFETY: each target's pointers are valid by the caller's contract.
        .map(|(i, t)| unsafe { target_from_c(i, t) })
        .collect::<Result<Vec<_>, _>>()?;
    // SAFETY: the host passes NUL-terminated JSON strings.
    let robot: RobotState = unsafe { host_json(request.robot_json, "robot_json", "a RobotState") }?;
    // SAFETY: as above.
    let collision: CollisionWorld =
        unsafe { host_json(request.collision_json, "collision_json", "a CollisionWorld") }?;
    // SAFETY: the observation, when not NULL, is valid for the call.
    let observation = match unsafe { request.observation.as_ref() } {
        None => None,
        // SAFETY: as above.
        Some(view) => Some(unsafe { observation_from_c(view) }?),
    };
    Ok(ExecuteRequest {
        step: request.step,
        targets,
        robot,
        observation,
        collision,
    })
}

/// # Safety
/// The view's pointers are valid as the header describes.
unsafe fn observation_from_c(view: &PvlaObservationView) -> Result<Observation, ExecutionError> {
    let invalid = ExecutionError::InvalidRequest;
    // SAFETY: the caller's contract.
    let meta: ObservationMeta = unsafe {
        host_json(
            view.meta_json,
            "observation meta_json",
            "observation metadata",
        )
    }?;
    if view.rgb.is_null() || view.width == 0 || view.height == 0 {
        return Err(invalid(format!(
            "observation rgb is {}x{} at {:?}",
            view.width, view.height, view.rgb
        )));
    }
    let rgb_len = view.width as usize * view.height as usize * 3;
    // SAFETY: the host passes width * height * 3 bytes.
    let rgb = unsafe { slice::from_raw_parts(view.rgb, rgb_len) }.to_vec();
    let depth = if view.depth.is_null() {
        None
    } else {
        let len = view.depth_width as usize * view.depth_height as usize;
        Some(DepthImage {
            width: view.depth_width,
            height: view.depth_height,
            // SAFETY: the host passes depth_width * depth_height floats.
            data: unsafe { slice::from_raw_parts(view.depth, len) }.to_vec(),
        })
    };
    Ok(Observation {
        rgb: RgbImage {
            width: view.width,
            height: view.height,
            data: rgb,
        },
        depth,
        camera: meta.camera,
        robot: meta.robot,
        instruction: meta.instruction,
        fields: meta.fields,
    })
}

fn grasp_from_c(slot: &str, g: &PvlaGraspPose) -> Result<GraspPose, ExecutionError> {
    let source = abi::grasp_source_from_code(g.source).ok_or_else(|| {
        ExecutionError::InvalidRequest(format!(
            "slot `{slot}` grasp has unknown source code {}",
            g.source
        ))
    })?;
    Ok(GraspPose {
        position: g.position,
        closing_axis: g.closing_axis,
        yaw: g.yaw,
        object_width_m: g.object_width_m,
        opening_m: g.opening_m,
        support_z: g.support_z,
        surface_z: g.surface_z,
        source,
        object_centre: match g.has_object_centre {
            0 => None,
            1 => Some(g.object_centre),
            other => {
                return Err(ExecutionError::InvalidRequest(format!(
                    "slot `{slot}` grasp has has_object_centre = {other} (0 or 1)"
                )));
            }
        },
    })
}

/// # Safety
/// As [`request_from_c`], for one target.
unsafe fn target_from_c(index: usize, t: &PvlaSlotTarget) -> Result<SlotTarget, ExecutionError> {
    let invalid = ExecutionError::InvalidRequest;
    // SAFETY: the caller's contract.
    let slot = unsafe { host_str(t.slot, &format!("target {index} slot")) }?.to_string();
    // SAFETY: the caller's contract.
    let head = unsafe { host_str(t.head, &format!("slot `{slot}` head")) }?.to_string();
    let kind = abi::kind_from_code(t.kind)
        .ok_or_else(|| invalid(format!("slot `{slot}` has unknown kind code {}", t.kind)))?;
    let flag = |value: u32, name: &str| match value {
        0 => Ok(false),
        1 => Ok(true),
        other => Err(invalid(format!(
            "slot `{slot}` {name} is {other}, must be 0 or 1"
        ))),
    };
    let orientation_xyzw =
        flag(t.has_orientation, "has_orientation")?.then_some(t.orientation_xyzw);
    let grasp = if flag(t.has_grasp, "has_grasp")? {
        Some(grasp_from_c(&slot, &t.grasp)?)
    } else {
        None
    };
    let heatmap = if t.heatmap.is_null() {
        if t.heatmap_height != 0 || t.heatmap_width != 0 {
            return Err(invalid(format!(
                "slot `{slot}` heatmap is NULL but its size is {}x{}",
                t.heatmap_height, t.heatmap_width
            )));
        }
        None
    } else {
        let len = t
            .heatmap_height
            .checked_mul(t.heatmap_width)
            .ok_or_else(|| {
                invalid(format!(
                    "slot `{slot}` heatmap size {}x{} overflows",
                    t.heatmap_height, t.heatmap_width
                ))
            })?;
        Some(Heatmap {
            height: t.heatmap_height,
            width: t.heatmap_width,
            // SAFETY: the host passes height * width floats.
            data: unsafe { slice::from_raw_parts(t.heatmap, len) }.to_vec(),
        })
    };
    let trajectory = if t.trajectory.is_null() {
        if t.trajectory_len != 0 {
            return Err(invalid(format!(
                "slot `{slot}` trajectory is NULL but trajectory_len is {}",
                t.trajectory_len
            )));
        }
        None
    } else {
        let len = t.trajectory_len.checked_mul(2).ok_or_else(|| {
            invalid(format!(
                "slot `{slot}` trajectory_len {} overflows",
                t.trajectory_len
            ))
        })?;
        // SAFETY: the host passes trajectory_len interleaved (x, y) pairs.
        let flat = unsafe { slice::from_raw_parts(t.trajectory, len) };
        Some(flat.chunks_exact(2).map(|p| [p[0], p[1]]).collect())
    };
    Ok(SlotTarget {
        slot,
        head,
        kind,
        position: t.position,
        orientation_xyzw,
        image_point: t.image_point,
        heatmap,
        trajectory,
        grasp,
    })
}
