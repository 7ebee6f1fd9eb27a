//! Executor plugins (`pvla_executor.h`): [`PluginLibrary`] and [`PluginExecutor`].

use std::ffi::{CString, c_char, c_void};
use std::path::Path;
use std::ptr;

use pvla_interface::{
    EpisodeSpec, ExecuteRequest, ExecuteStep, ExecutorDescription, GraspPose, Observation,
};

use super::{Calls, Opened, answers, json_cstring, object_config};
use crate::abi::{
    self, CreateFn, DescribeFn, DestroyFn, ExecuteFn, PvlaExecuteRequest, PvlaExecutorVtable,
    PvlaGraspPose, PvlaObservationView, PvlaSlotTarget, ResetFn,
};
use crate::{Executor, ExecutorError, validate_request};

/// The vtable of a loaded plugin, every entry checked non-NULL.
#[derive(Clone, Copy)]
struct Vtable {
    create: CreateFn,
    describe: DescribeFn,
    reset: ResetFn,
    execute: ExecuteFn,
    destroy: DestroyFn,
}

/// A loaded, version-checked executor plugin. Cheap to clone; the library
/// behind it stays loaded for the life of the process.
#[derive(Clone)]
pub struct PluginLibrary {
    calls: Calls,
    sha256: String,
    abi_version: u32,
    vtable: Vtable,
}

impl std::fmt::Debug for PluginLibrary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PluginLibrary")
            .field("path", &self.calls.path)
            .field("sha256", &self.sha256)
            .field("abi_version", &self.abi_version)
            .finish_non_exhaustive()
    }
}

impl PluginLibrary {
    /// Loads the executor plugin at `path`. With `expected_sha256` (64 hex
    /// digits, any case), a file with another hash is refused before it is
    /// opened.
    pub fn load(path: &Path, expected_sha256: Option<&str>) -> Result<Self, ExecutorError> {
        let opened = Opened::open(path, expected_sha256)?;
        let abi_version = opened.abi_version(abi::ABI_VERSION_SYMBOL)?;
        if abi_version != abi::PVLA_EXECUTOR_ABI_VERSION {
            return Err(ExecutorError::AbiMismatch {
                path: opened.path,
                plugin: abi_version,
                host: abi::PVLA_EXECUTOR_ABI_VERSION,
            });
        }
        // SAFETY: the version matched, so the vtable has this layout.
        let table: &PvlaExecutorVtable = unsafe { opened.vtable(abi::VTABLE_SYMBOL) }?;
        let entry = |name: &str| ExecutorError::PluginProtocol {
            path: opened.path.clone(),
            function: abi::VTABLE_SYMBOL,
            message: format!("vtable entry `{name}` is NULL"),
        };
        let vtable = Vtable {
            create: table.create.ok_or_else(|| entry("create"))?,
            describe: table.describe.ok_or_else(|| entry("describe"))?,
            reset: table.reset.ok_or_else(|| entry("reset"))?,
            execute: table.execute.ok_or_else(|| entry("execute"))?,
            destroy: table.destroy.ok_or_else(|| entry("destroy"))?,
        };
        let free_string = table.free_string.ok_or_else(|| entry("free_string"))?;
        Ok(PluginLibrary {
            calls: Calls {
                path: opened.path,
                free_string,
            },
            sha256: opened.sha256,
            abi_version,
            vtable,
        })
    }

    /// The canonical path the library was loaded from.
    pub fn path(&self) -> &Path {
        &self.calls.path
    }

    /// The lowercase hex sha256 of the file, for pinning it in a pipeline.
    pub fn sha256(&self) -> &str {
        &self.sha256
    }

    /// What the plugin's `pvla_executor_abi_version()` returned.
    pub fn abi_version(&self) -> u32 {
        self.abi_version
    }

    /// Creates an executor from its pipeline `config` table (a JSON object),
    /// and reads its description.
    pub fn create(&self, config: &serde_json::Value) -> Result<PluginExecutor, ExecutorError> {
        object_config(config, self.path())?;
        let instance = self.instantiate(&config.to_string())?;
        let description = instance.describe()?;
        Ok(PluginExecutor {
            instance,
            description,
        })
    }

    /// Calls the plugin's `create` with `config_json` as given, with none of
    /// the host's checks (the conformance suite sends it invalid configs).
    pub(crate) fn instantiate(&self, config_json: &str) -> Result<PluginInstance, ExecutorError> {
        let config = CString::new(config_json).map_err(|_| {
            ExecutorError::InvalidConfig(format!("config {config_json:?} contains a NUL byte"))
        })?;
        let mut handle: *mut c_void = ptr::null_mut();
        let mut error: *mut c_char = ptr::null_mut();
        // SAFETY: both out pointers point to live locals; the config string
        // outlives the call.
        let status = unsafe { (self.vtable.create)(config.as_ptr(), &mut handle, &mut error) };
        if status == abi::PVLA_STATUS_OK {
            // A plugin may set an (ignored) message on success; it is still ours to free.
            self.calls.discard(error);
            if handle.is_null() {
                return Err(self
                    .calls
                    .protocol("create", "returned PVLA_STATUS_OK and a NULL handle"));
            }
            return Ok(PluginInstance {
                library: self.clone(),
                handle,
            });
        }
        let message = self.calls.take_string("create", error)?;
        Err(self.calls.status_error("create", status, message))
    }
}

/// One executor handle inside a plugin, destroyed on drop. Requests are sent
/// as given; [`PluginExecutor`] adds the host's request checks.
pub(crate) struct PluginInstance {
    library: PluginLibrary,
    handle: *mut c_void,
}

// SAFETY: the ABI lets a handle move between threads as long as one thread
// uses it at a time. `PluginInstance` is not `Sync`, so a `&self` call and a
// `&mut self` call can never overlap on two threads.
unsafe impl Send for PluginInstance {}

impl PluginInstance {
    pub(crate) fn describe(&self) -> Result<ExecutorDescription, ExecutorError> {
        let calls = &self.library.calls;
        // SAFETY: a live handle and a live out pointer.
        let text = calls.call("describe", |out| unsafe {
            (self.library.vtable.describe)(self.handle, out)
        })?;
        answers::executor_description(calls, &text)
    }

    pub(crate) fn reset(&mut self, episode: &EpisodeSpec) -> Result<(), ExecutorError> {
        let calls = &self.library.calls;
        let episode = json_cstring(episode)?;
        // SAFETY: a live handle; the episode string outlives the call.
        let text = calls.call("reset", |out| unsafe {
            (self.library.vtable.reset)(self.handle, episode.as_ptr(), out)
        })?;
        let _: serde_json::Map<String, serde_json::Value> =
            calls.parse("reset", "a JSON object", &text)?;
        Ok(())
    }

    /// Sends `request` without the host's value checks (buffer sizes are
    /// still checked: they keep the plugin's reads in bounds); the answer is
    /// still parsed and validated.
    pub(crate) fn execute_unchecked(
        &mut self,
        request: &ExecuteRequest,
    ) -> Result<ExecuteStep, ExecutorError> {
        let calls = &self.library.calls;
        let c_request = CRequest::new(request)?;
        // SAFETY: a live handle; every pointer in the request points into
        // `c_request` or `request`, both alive until after the call.
        let text = calls.call("execute", |out| unsafe {
            (self.library.vtable.execute)(self.handle, &c_request.raw, out)
        })?;
        answers::execute_step(calls, &text)
    }
}

impl Drop for PluginInstance {
    fn drop(&mut self) {
        // SAFETY: the handle came from `create` and is destroyed exactly once.
        unsafe { (self.library.vtable.destroy)(self.handle) };
    }
}

/// The C view of a [`GraspPose`].
pub(crate) fn grasp_to_c(grasp: &GraspPose) -> PvlaGraspPose {
    PvlaGraspPose {
        position: grasp.position,
        closing_axis: grasp.closing_axis,
        yaw: grasp.yaw,
        object_width_m: grasp.object_width_m,
        opening_m: grasp.opening_m,
        support_z: grasp.support_z,
        surface_z: grasp.surface_z,
        source: abi::grasp_source_code(grasp.source),
        has_object_centre: u32::from(grasp.object_centre.is_some()),
        object_centre: grasp.object_centre.unwrap_or_default(),
    }
}

/// The C view of an [`Observation`]: owns the metadata string, borrows the
/// images.
struct CObservation {
    raw: PvlaObservationView,
    _meta: CString,
}

impl CObservation {
    fn new(observation: &Observation) -> Result<Self, ExecutorError> {
        observation
            .rgb
            .validate()
            .map_err(|e| ExecutorError::InvalidRequest(format!("observation rgb: {e}")))?;
        let (depth, depth_width, depth_height) = match &observation.depth {
            Some(d) => {
                if d.data.len() != d.width as usize * d.height as usize {
                    return Err(ExecutorError::InvalidRequest(format!(
                        "observation depth is {}x{} but has {} values",
                        d.width,
                        d.height,
                        d.data.len()
                    )));
                }
                (d.data.as_ptr(), d.width, d.height)
            }
            None => (ptr::null(), 0, 0),
        };
        let meta = json_cstring(&abi::ObservationMeta {
            camera: observation.camera.clone(),
            robot: observation.robot.clone(),
            instruction: observation.instruction.clone(),
            fields: observation.fields.clone(),
        })?;
        Ok(CObservation {
            raw: PvlaObservationView {
                rgb: observation.rgb.data.as_ptr(),
                width: observation.rgb.width,
                height: observation.rgb.height,
                depth,
                depth_width,
                depth_height,
                meta_json: meta.as_ptr(),
            },
            _meta: meta,
        })
    }
}

/// The C view of an [`ExecuteRequest`]: owns the strings, borrows the
/// heatmaps, trajectories and images from the request it was made from.
struct CRequest<'a> {
    raw: PvlaExecuteRequest,
    _targets: Vec<PvlaSlotTarget>,
    _names: Vec<CString>,
    _robot: CString,
    _collision: CString,
    _observation: Option<Box<CObservation>>,
    _request: std::marker::PhantomData<&'a ExecuteRequest>,
}

impl<'a> CRequest<'a> {
    fn new(request: &'a ExecuteRequest) -> Result<Self, ExecutorError> {
        let mut names = Vec::with_capacity(request.targets.len() * 2);
        let mut targets = Vec::with_capacity(request.targets.len());
        for target in &request.targets {
            let c = |s: &str, field: &str| {
                CString::new(s).map_err(|_| {
                    ExecutorError::InvalidRequest(format!(
                        "slot {:?} {field} {s:?} contains a NUL byte",
                        target.slot
                    ))
                })
            };
            let slot = c(&target.slot, "name")?;
            let head = c(&target.head, "head")?;
            let (heatmap, heatmap_height, heatmap_width) = match &target.heatmap {
                Some(h) => {
                    // The plugin reads height * width values: never more than there are.
                    if h.height.checked_mul(h.width) != Some(h.data.len()) {
                        return Err(ExecutorError::InvalidRequest(format!(
                            "slot `{}` heatmap is {}x{} but has {} values",
                            target.slot,
                            h.height,
                            h.width,
                            h.data.len()
                        )));
                    }
                    (h.data.as_ptr(), h.height, h.width)
                }
                None => (ptr::null(), 0, 0),
            };
            let (trajectory, trajectory_len) = match &target.trajectory {
                Some(t) => (t.as_ptr().cast::<f64>(), t.len()),
                None => (ptr::null(), 0),
            };
            targets.push(PvlaSlotTarget {
                // A CString's buffer is on the heap, so moving it into
                // `names` below keeps this pointer valid.
                slot: slot.as_ptr(),
                head: head.as_ptr(),
                kind: abi::kind_code(target.kind),
                has_orientation: u32::from(target.orientation_xyzw.is_some()),
                position: target.position,
                orientation_xyzw: target.orientation_xyzw.unwrap_or([0.0, 0.0, 0.0, 1.0]),
                image_point: target.image_point,
                heatmap,
                heatmap_height,
                heatmap_width,
                trajectory,
                trajectory_len,
                has_grasp: u32::from(target.grasp.is_some()),
                grasp: target.grasp.as_ref().map(grasp_to_c).unwrap_or_default(),
            });
            names.push(slot);
            names.push(head);
        }
        let robot = json_cstring(&request.robot)?;
        let collision = json_cstring(&request.collision)?;
        let observation = request
            .observation
            .as_ref()
            .map(|o| CObservation::new(o).map(Box::new))
            .transpose()?;
        let raw = PvlaExecuteRequest {
            step: request.step,
            targets: targets.as_ptr(),
            target_count: targets.len(),
            robot_json: robot.as_ptr(),
            collision_json: collision.as_ptr(),
            // Boxed, so the pointer survives the move into `Self`.
            observation: observation
                .as_ref()
                .map_or(ptr::null(), |o| &o.raw as *const PvlaObservationView),
        };
        Ok(CRequest {
            raw,
            _targets: targets,
            _names: names,
            _robot: robot,
            _collision: collision,
            _observation: observation,
            _request: std::marker::PhantomData,
        })
    }
}

/// An executor living in a plugin, behind the same [`Executor`] trait as a
/// built-in one. Requests are checked with [`validate_request`] before they
/// cross; answers with [`validate_step`] after, and each command's kind
/// against the kinds the executor described.
pub struct PluginExecutor {
    instance: PluginInstance,
    description: ExecutorDescription,
}

impl PluginExecutor {
    /// Loads the plugin at `path` (pinned to `sha256` if given) and creates
    /// an executor from `config`.
    pub fn open(
        path: &Path,
        sha256: Option<&str>,
        config: &serde_json::Value,
    ) -> Result<Self, ExecutorError> {
        PluginLibrary::load(path, sha256)?.create(config)
    }

    /// The library this executor lives in.
    pub fn library(&self) -> &PluginLibrary {
        &self.instance.library
    }
}

impl Executor for PluginExecutor {
    /// The description the plugin gave when the executor was created.
    fn describe(&self) -> ExecutorDescription {
        self.description.clone()
    }

    fn reset(&mut self, episode: &EpisodeSpec) -> Result<(), ExecutorError> {
        self.instance.reset(episode)
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutorError> {
        validate_request(request)?;
        let step = self.instance.execute_unchecked(request)?;
        if let Some(command) = step
            .commands
            .iter()
            .find(|c| !self.description.commands.contains(&c.kind()))
        {
            return Err(self.instance.library.calls.protocol(
                "execute",
                format!(
                    "sent a `{}` command, which its description does not list (it lists {:?})",
                    command.kind(),
                    self.description.commands
                ),
            ));
        }
        Ok(step)
    }
}
