//! The world half of the SDK: [`world_vtable`]. The handle keeps the last
//! observation, whose buffers the host reads until its next call.

use std::ffi::{c_char, c_void};
use std::ptr;

use pvla_interface::{Command, EpisodeSpec, Observation};

use super::{encode, encode_description, host_json, internal, report, with_instance};
use pvla_execution::abi::{self, ObservationMeta, PvlaObservationOut, PvlaWorldVtable};
use pvla_execution::{
    ExecutionError, FromConfig, World, validate_apply_report, validate_evaluation, validate_grasp,
    validate_observation, validate_scene_boxes,
};

/// What a world handle keeps besides the world: the observation whose
/// buffers were handed out last.
#[derive(Default)]
struct Kept {
    observation: Option<Observation>,
}

/// The vtable of `T`'s world plugin; used by [`crate::export_world!`].
pub const fn world_vtable<T: World + FromConfig>() -> PvlaWorldVtable {
    PvlaWorldVtable {
        create: Some(create::<T>),
        describe: Some(describe::<T>),
        reset: Some(reset::<T>),
        observe: Some(observe::<T>),
        apply: Some(apply::<T>),
        evaluate: Some(evaluate::<T>),
        collision_boxes: Some(collision_boxes::<T>),
        grasp_hint: Some(grasp_hint::<T>),
        destroy: Some(destroy::<T>),
        free_string: Some(super::free_string),
    }
}

unsafe extern "C" fn create<T: World + FromConfig>(
    config_json: *const c_char,
    world_out: *mut *mut c_void,
    error_out: *mut *mut c_char,
) -> i32 {
    // SAFETY: the host's pointers.
    unsafe { super::create::<T, Kept>(config_json, world_out, error_out) }
}

unsafe extern "C" fn destroy<T: World>(world: *mut c_void) {
    // SAFETY: a handle from `create::<T>`, destroyed once.
    unsafe { super::destroy::<T, Kept>(world) }
}

unsafe extern "C" fn describe<T: World>(world: *mut c_void, out: *mut *mut c_char) -> i32 {
    // SAFETY: the host passes a live handle.
    let result = unsafe {
        with_instance::<T, Kept, _>(world, "describe", |w, _| encode_description(&w.describe()))
    };
    // SAFETY: the host's out pointer.
    unsafe { report(out, result) }
}

/// Keeps `observation` in the handle and points `out` at its buffers.
///
/// # Safety
/// `out` is NULL or writable.
unsafe fn hand_out<T>(
    kept: &mut Kept,
    observation: Observation,
    out: *mut PvlaObservationOut,
) -> Result<(), ExecutionError> {
    if out.is_null() {
        return Err(ExecutionError::InvalidRequest("obs is NULL".into()));
    }
    validate_observation(&observation)
        .map_err(|e| internal::<T>(format!("the world returned an {e}")))?;
    let meta = encode(&ObservationMeta {
        camera: observation.camera.clone(),
        robot: observation.robot.clone(),
        instruction: observation.instruction.clone(),
        fields: observation.fields.clone(),
    })?;
    let observation = kept.observation.insert(observation);
    let (depth, depth_width, depth_height) = match &observation.depth {
        Some(d) => (d.data.as_ptr(), d.width, d.height),
        None => (ptr::null(), 0, 0),
    };
    // SAFETY: checked non-NULL; the buffers live in the handle until the
    // next observation replaces them.
    unsafe {
        *out = PvlaObservationOut {
            rgb: observation.rgb.data.as_ptr(),
            width: observation.rgb.width,
            height: observation.rgb.height,
            depth,
            depth_width,
            depth_height,
            meta_json: super::c_string(meta),
        };
    }
    Ok(())
}

/// Reports an observation call: on error, the message goes to `error_out`.
///
/// # Safety
/// `error_out` is NULL or writable.
unsafe fn report_observation(
    error_out: *mut *mut c_char,
    result: Result<(), ExecutionError>,
) -> i32 {
    match result {
        Ok(()) => abi::PVLA_STATUS_OK,
        // SAFETY: the caller's contract.
        Err(e) => unsafe { report(error_out, Err(e)) },
    }
}

unsafe extern "C" fn reset<T: World>(
    world: *mut c_void,
    episode_json: *const c_char,
    obs: *mut PvlaObservationOut,
    error_out: *mut *mut c_char,
) -> i32 {
    // SAFETY: a live handle, a NUL-terminated episode, the host's out pointers.
    let result = unsafe {
        with_instance::<T, Kept, _>(world, "reset", |w, kept| {
            let episode: EpisodeSpec = host_json(episode_json, "episode_json", "an EpisodeSpec")?;
            let observation = w.reset(&episode)?;
            hand_out::<T>(kept, observation, obs)
        })
    };
    // SAFETY: the host's out pointer.
    unsafe { report_observation(error_out, result) }
}

unsafe extern "C" fn observe<T: World>(
    world: *mut c_void,
    obs: *mut PvlaObservationOut,
    error_out: *mut *mut c_char,
) -> i32 {
    // SAFETY: a live handle and the host's out pointers.
    let result = unsafe {
        with_instance::<T, Kept, _>(world, "observe", |w, kept| {
            let observation = w.observe()?;
            hand_out::<T>(kept, observation, obs)
        })
    };
    // SAFETY: the host's out pointer.
    unsafe { report_observation(error_out, result) }
}

unsafe extern "C" fn apply<T: World>(
    world: *mut c_void,
    command_json: *const c_char,
    out: *mut *mut c_char,
) -> i32 {
    // SAFETY: a live handle and a NUL-terminated command.
    let result = unsafe {
        with_instance::<T, Kept, _>(world, "apply", |w, _| {
            let command: Command = host_json(command_json, "command_json", "a Command")?;
            command
                .validate()
                .map_err(|e| ExecutionError::InvalidRequest(e.to_string()))?;
            let report = w.apply(&command)?;
            validate_apply_report(&report)
                .map_err(|e| internal::<T>(format!("the world returned an {e}")))?;
            encode(&report)
        })
    };
    // SAFETY: the host's out pointer.
    unsafe { report(out, result) }
}

unsafe extern "C" fn evaluate<T: World>(world: *mut c_void, out: *mut *mut c_char) -> i32 {
    // SAFETY: a live handle.
    let result = unsafe {
        with_instance::<T, Kept, _>(world, "evaluate", |w, _| {
            let evaluation = w.evaluate()?;
            validate_evaluation(&evaluation)
                .map_err(|e| internal::<T>(format!("the world returned an {e}")))?;
            encode(&evaluation)
        })
    };
    // SAFETY: the host's out pointer.
    unsafe { report(out, result) }
}

unsafe extern "C" fn collision_boxes<T: World>(world: *mut c_void, out: *mut *mut c_char) -> i32 {
    // SAFETY: a live handle.
    let result = unsafe {
        with_instance::<T, Kept, _>(world, "collision_boxes", |w, _| {
            let boxes = w.collision_boxes()?;
            validate_scene_boxes(&boxes)
                .map_err(|e| internal::<T>(format!("the world returned an {e}")))?;
            encode(&boxes)
        })
    };
    // SAFETY: the host's out pointer.
    unsafe { report(out, result) }
}

unsafe extern "C" fn grasp_hint<T: World>(
    world: *mut c_void,
    pick: *const f64,
    out: *mut *mut c_char,
) -> i32 {
    // SAFETY: a live handle; `pick` is NULL or 3 doubles.
    let result = unsafe {
        with_instance::<T, Kept, _>(world, "grasp_hint", |w, _| {
            if pick.is_null() {
                return Err(ExecutionError::InvalidRequest("pick is NULL".into()));
            }
            let pick = *pick.cast::<[f64; 3]>();
            if let Some(v) = pick.iter().find(|v| !v.is_finite()) {
                return Err(ExecutionError::InvalidRequest(format!(
                    "grasp_hint pick point holds {v}"
                )));
            }
            let grasp = w.grasp_hint(pick)?;
            validate_grasp(&grasp)
                .map_err(|e| internal::<T>(format!("the world returned an {e}")))?;
            encode(&grasp)
        })
    };
    // SAFETY: the host's out pointer.
    unsafe { report(out, result) }
}
