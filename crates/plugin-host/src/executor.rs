//! Executor plugins (`pvla_executor.h`): [`PluginLibrary`] and [`PluginExecutor`].

use std::ffi::CString;
use std::path::{Path, PathBuf};
use std::ptr;

use pvla_interface::{
    EpisodeSpec, ExecuteRequest, ExecuteStep, ExecutorDescription, GraspPose, Observation,
};

use crate::library::{Instance, Library, PluginAbi};
use crate::{answers, json_cstring};
use pvla_execution::abi::{
    self, CreateFn, DescribeFn, DestroyFn, ExecuteFn, FreeStringFn, PvlaExecuteRequest,
    PvlaExecutorVtable, PvlaGraspPose, PvlaObservationView, PvlaSlotTarget, ResetFn,
};
use pvla_execution::{ExecutionError, Executor, validate_request};

/// The entries of a loaded executor plugin's vtable, every one checked non-NULL.
#[derive(Clone, Copy)]
pub struct ExecutorEntries {
    create: CreateFn,
    describe: DescribeFn,
    reset: ResetFn,
    execute: ExecuteFn,
    destroy: DestroyFn,
    free_string: FreeStringFn,
}

/// The executor ABI (`pvla_executor.h`).
pub struct ExecutorAbi;

impl PluginAbi for ExecutorAbi {
    const LIBRARY: &'static str = "PluginLibrary";
    const VERSION_SYMBOL: &'static str = abi::ABI_VERSION_SYMBOL;
    const VTABLE_SYMBOL: &'static str = abi::VTABLE_SYMBOL;
    const VERSION: u32 = abi::PVLA_EXECUTOR_ABI_VERSION;
    type Vtable = PvlaExecutorVtable;
    type Entries = ExecutorEntries;

    fn mismatch(path: PathBuf, plugin: u32) -> ExecutionError {
        ExecutionError::AbiMismatch {
            path,
            plugin,
            host: Self::VERSION,
        }
    }

    fn entries(
        table: &PvlaExecutorVtable,
        null: &dyn Fn(&str) -> ExecutionError,
    ) -> Result<ExecutorEntries, ExecutionError> {
        Ok(ExecutorEntries {
            create: table.create.ok_or_else(|| null("create"))?,
            describe: table.describe.ok_or_else(|| null("describe"))?,
            reset: table.reset.ok_or_else(|| null("reset"))?,
            execute: table.execute.ok_or_else(|| null("execute"))?,
            destroy: table.destroy.ok_or_else(|| null("destroy"))?,
            free_string: table.free_string.ok_or_else(|| null("free_string"))?,
        })
    }

    fn create(entries: &ExecutorEntries) -> CreateFn {
        entries.create
    }

    fn destroy(entries: &ExecutorEntries) -> DestroyFn {
        entries.destroy
    }

    fn free_string(entries: &ExecutorEntries) -> FreeStringFn {
        entries.free_string
    }
}

/// A loaded, version-checked executor plugin.
pub type PluginLibrary = Library<ExecutorAbi>;

/// One executor handle inside a plugin. Requests are sent as given;
/// [`PluginExecutor`] adds the host's request checks.
pub type PluginInstance = Instance<ExecutorAbi>;

impl PluginLibrary {
    /// Creates an executor from its pipeline `config` table (a JSON object),
    /// and reads its description.
    pub fn create(&self, config: &serde_json::Value) -> Result<PluginExecutor, ExecutionError> {
        let instance = self.instantiate_checked(config)?;
        let description = instance.describe()?;
        Ok(PluginExecutor {
            instance,
            description,
        })
    }
}

impl PluginInstance {
    pub fn describe(&self) -> Result<ExecutorDescription, ExecutionError> {
        let calls = self.calls();
        // SAFETY: a live handle and a live out pointer.
        let text = calls.call("describe", |out| unsafe {
            (self.library.entries.describe)(self.handle, out)
        })?;
        answers::executor_description(calls, &text)
    }

    pub fn reset(&mut self, episode: &EpisodeSpec) -> Result<(), ExecutionError> {
        let calls = self.calls();
        let episode = json_cstring(episode)?;
        // SAFETY: a live handle; the episode string outlives the call.
        let text = calls.call("reset", |out| unsafe {
            (self.library.entries.reset)(self.handle, episode.as_ptr(), out)
        })?;
        let _: serde_json::Map<String, serde_json::Value> =
            calls.parse("reset", "a JSON object", &text)?;
        Ok(())
    }

    /// Sends `request` without the host's value checks (buffer sizes are
    /// still checked: they keep the plugin's reads in bounds); the answer is
    /// still parsed and validated.
    pub fn execute_unchecked(
        &mut self,
        request: &ExecuteRequest,
    ) -> Result<ExecuteStep, ExecutionError> {
        let calls = self.calls();
        let c_request = CRequest::new(request)?;
        // SAFETY: a live handle; every pointer in the request points into
        // `c_request` or `request`, both alive until after the call.
        let text = calls.call("execute", |out| unsafe {
            (self.library.entries.execute)(self.handle, &c_request.raw, out)
        })?;
        answers::execute_step(calls, &text)
    }
}

/// The C view of a [`GraspPose`].
pub fn grasp_to_c(grasp: &GraspPose) -> PvlaGraspPose {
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
    fn new(observation: &Observation) -> Result<Self, ExecutionError> {
        observation
            .rgb
            .validate()
            .map_err(|e| ExecutionError::InvalidRequest(format!("observation rgb: {e}")))?;
        let (depth, depth_width, depth_height) = match &observation.depth {
            Some(d) => {
                if d.data.len() != d.width as usize * d.height as usize {
                    return Err(ExecutionError::InvalidRequest(format!(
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
    fn new(request: &'a ExecuteRequest) -> Result<Self, ExecutionError> {
        let mut names = Vec::with_capacity(request.targets.len() * 2);
        let mut targets = Vec::with_capacity(request.targets.len());
        for target in &request.targets {
            let c = |s: &str, field: &str| {
                CString::new(s).map_err(|_| {
                    ExecutionError::InvalidRequest(format!(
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
                        return Err(ExecutionError::InvalidRequest(format!(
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
    ) -> Result<Self, ExecutionError> {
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

    fn reset(&mut self, episode: &EpisodeSpec) -> Result<(), ExecutionError> {
        self.instance.reset(episode)
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutionError> {
        validate_request(request)?;
        let step = self.instance.execute_unchecked(request)?;
        if let Some(command) = step
            .commands
            .iter()
            .find(|c| !self.description.commands.contains(&c.kind()))
        {
            return Err(self.instance.calls().protocol(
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
