//! World plugins (`pvla_world.h`): [`WorldLibrary`] and [`PluginWorld`].

use std::ffi::{CString, c_char, c_void};
use std::path::Path;
use std::ptr;
use std::slice;

use pvla_interface::{
    ApplyReport, Command, DepthImage, EpisodeSpec, Evaluation, GraspPose, Observation, RgbImage,
    SceneBox, WorldDescription,
};

use super::{Calls, Opened, answers, json_cstring, object_config};
use crate::abi::{
    self, CreateFn, DescribeFn, DestroyFn, ObservationMeta, PvlaObservationOut, PvlaWorldVtable,
    WorldApplyFn, WorldGraspHintFn, WorldObserveFn, WorldQueryFn, WorldResetFn,
};
use crate::{ExecutorError, World, validate_observation};

/// The capability tag of [`World::collision_boxes`].
pub const COLLISION_BOXES: &str = "collision_boxes";
/// The capability tag of [`World::grasp_hint`].
pub const GRASP_HINT: &str = "grasp_hint";

#[derive(Clone, Copy)]
struct Vtable {
    create: CreateFn,
    describe: DescribeFn,
    reset: WorldResetFn,
    observe: WorldObserveFn,
    apply: WorldApplyFn,
    evaluate: WorldQueryFn,
    collision_boxes: WorldQueryFn,
    grasp_hint: WorldGraspHintFn,
    destroy: DestroyFn,
}

/// A loaded, version-checked world plugin. Cheap to clone; the library
/// stays loaded for the life of the process.
#[derive(Clone)]
pub struct WorldLibrary {
    calls: Calls,
    sha256: String,
    abi_version: u32,
    vtable: Vtable,
}

impl std::fmt::Debug for WorldLibrary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorldLibrary")
            .field("path", &self.calls.path)
            .field("sha256", &self.sha256)
            .field("abi_version", &self.abi_version)
            .finish_non_exhaustive()
    }
}

impl WorldLibrary {
    /// Loads the world plugin at `path`, pinned as [`crate::PluginLibrary::load`] is.
    pub fn load(path: &Path, expected_sha256: Option<&str>) -> Result<Self, ExecutorError> {
        let opened = Opened::open(path, expected_sha256)?;
        let abi_version = opened.abi_version(abi::WORLD_ABI_VERSION_SYMBOL)?;
        if abi_version != abi::PVLA_WORLD_ABI_VERSION {
            return Err(ExecutorError::WorldAbiMismatch {
                path: opened.path,
                plugin: abi_version,
                host: abi::PVLA_WORLD_ABI_VERSION,
            });
        }
        // SAFETY: the version matched, so the vtable has this layout.
        let table: &PvlaWorldVtable = unsafe { opened.vtable(abi::WORLD_VTABLE_SYMBOL) }?;
        let entry = |name: &str| ExecutorError::PluginProtocol {
            path: opened.path.clone(),
            function: abi::WORLD_VTABLE_SYMBOL,
            message: format!("vtable entry `{name}` is NULL"),
        };
        let vtable = Vtable {
            create: table.create.ok_or_else(|| entry("create"))?,
            describe: table.describe.ok_or_else(|| entry("describe"))?,
            reset: table.reset.ok_or_else(|| entry("reset"))?,
            observe: table.observe.ok_or_else(|| entry("observe"))?,
            apply: table.apply.ok_or_else(|| entry("apply"))?,
            evaluate: table.evaluate.ok_or_else(|| entry("evaluate"))?,
            collision_boxes: table
                .collision_boxes
                .ok_or_else(|| entry("collision_boxes"))?,
            grasp_hint: table.grasp_hint.ok_or_else(|| entry("grasp_hint"))?,
            destroy: table.destroy.ok_or_else(|| entry("destroy"))?,
        };
        let free_string = table.free_string.ok_or_else(|| entry("free_string"))?;
        Ok(WorldLibrary {
            calls: Calls {
                path: opened.path,
                free_string,
            },
            sha256: opened.sha256,
            abi_version,
            vtable,
        })
    }

    pub fn path(&self) -> &Path {
        &self.calls.path
    }

    pub fn sha256(&self) -> &str {
        &self.sha256
    }

    /// What the plugin's `pvla_world_abi_version()` returned.
    pub fn abi_version(&self) -> u32 {
        self.abi_version
    }

    /// Creates a world from its pipeline `config` table and reads its description.
    pub fn create(&self, config: &serde_json::Value) -> Result<PluginWorld, ExecutorError> {
        object_config(config, self.path())?;
        let instance = self.instantiate(&config.to_string())?;
        let description = instance.describe()?;
        Ok(PluginWorld {
            instance,
            description,
        })
    }

    /// Calls `create` with `config_json` as given (the conformance suite
    /// sends invalid configs).
    pub(crate) fn instantiate(&self, config_json: &str) -> Result<WorldInstance, ExecutorError> {
        let config = CString::new(config_json).map_err(|_| {
            ExecutorError::InvalidConfig(format!("config {config_json:?} contains a NUL byte"))
        })?;
        let mut handle: *mut c_void = ptr::null_mut();
        let mut error: *mut c_char = ptr::null_mut();
        // SAFETY: live out pointers; the config outlives the call.
        let status = unsafe { (self.vtable.create)(config.as_ptr(), &mut handle, &mut error) };
        if status == abi::PVLA_STATUS_OK {
            self.calls.discard(error);
            if handle.is_null() {
                return Err(self
                    .calls
                    .protocol("create", "returned PVLA_STATUS_OK and a NULL handle"));
            }
            return Ok(WorldInstance {
                library: self.clone(),
                handle,
            });
        }
        let message = self.calls.take_string("create", error)?;
        Err(self.calls.status_error("create", status, message))
    }
}

/// One world handle inside a plugin, destroyed on drop. Commands are sent
/// as given; [`PluginWorld`] adds the host's command checks.
pub(crate) struct WorldInstance {
    library: WorldLibrary,
    handle: *mut c_void,
}

// SAFETY: as for `PluginInstance`: one thread at a time, not `Sync`.
unsafe impl Send for WorldInstance {}

impl WorldInstance {
    fn calls(&self) -> &Calls {
        &self.library.calls
    }

    pub(crate) fn describe(&self) -> Result<WorldDescription, ExecutorError> {
        // SAFETY: a live handle and out pointer.
        let text = self.calls().call("describe", |out| unsafe {
            (self.library.vtable.describe)(self.handle, out)
        })?;
        answers::world_description(self.calls(), &text)
    }

    /// Copies an observation out of the world's buffers, freeing its metadata.
    fn observation(
        &self,
        function: &'static str,
        status: i32,
        out: PvlaObservationOut,
        error: *mut c_char,
    ) -> Result<Observation, ExecutorError> {
        let calls = self.calls();
        if status != abi::PVLA_STATUS_OK {
            calls.discard(out.meta_json);
            let message = calls.finish(function, status, error)?;
            return Err(calls.protocol(function, format!("unreachable: {message}")));
        }
        calls.discard(error);
        let meta = calls.take_string(function, out.meta_json)?;
        let meta: ObservationMeta = calls.parse(function, "observation metadata", &meta)?;
        let bad = |m: String| calls.protocol(function, m);
        if out.rgb.is_null() || out.width == 0 || out.height == 0 {
            return Err(bad(format!(
                "returned a {}x{} rgb image at {:?}; an observation needs pixels",
                out.width, out.height, out.rgb
            )));
        }
        let rgb_len = (out.width as usize)
            .checked_mul(out.height as usize)
            .and_then(|n| n.checked_mul(3))
            .ok_or_else(|| bad(format!("rgb size {}x{} overflows", out.width, out.height)))?;
        // SAFETY: the world promises width * height * 3 bytes, valid until
        // the next call on this handle; copied now.
        let rgb = unsafe { slice::from_raw_parts(out.rgb, rgb_len) }.to_vec();
        let depth = if out.depth.is_null() {
            None
        } else {
            let len = (out.depth_width as usize)
                .checked_mul(out.depth_height as usize)
                .ok_or_else(|| bad("depth size overflows".into()))?;
            // SAFETY: as for rgb, depth_width * depth_height floats.
            let data = unsafe { slice::from_raw_parts(out.depth, len) }.to_vec();
            Some(DepthImage {
                width: out.depth_width,
                height: out.depth_height,
                data,
            })
        };
        let observation = Observation {
            rgb: RgbImage {
                width: out.width,
                height: out.height,
                data: rgb,
            },
            depth,
            camera: meta.camera,
            robot: meta.robot,
            instruction: meta.instruction,
            fields: meta.fields,
        };
        validate_observation(&observation).map_err(|e| bad(e.to_string()))?;
        Ok(observation)
    }

    pub(crate) fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutorError> {
        let episode = json_cstring(episode)?;
        let mut out = PvlaObservationOut::empty();
        let mut error: *mut c_char = ptr::null_mut();
        // SAFETY: a live handle, live out pointers, the episode outlives the call.
        let status = unsafe {
            (self.library.vtable.reset)(self.handle, episode.as_ptr(), &mut out, &mut error)
        };
        self.observation("reset", status, out, error)
    }

    pub(crate) fn observe(&mut self) -> Result<Observation, ExecutorError> {
        let mut out = PvlaObservationOut::empty();
        let mut error: *mut c_char = ptr::null_mut();
        // SAFETY: a live handle and live out pointers.
        let status = unsafe { (self.library.vtable.observe)(self.handle, &mut out, &mut error) };
        self.observation("observe", status, out, error)
    }

    /// Sends `command` without the host's checks; the report is validated.
    pub(crate) fn apply_unchecked(
        &mut self,
        command: &Command,
    ) -> Result<ApplyReport, ExecutorError> {
        let command = json_cstring(command)?;
        // SAFETY: a live handle; the command outlives the call.
        let text = self.calls().call("apply", |out| unsafe {
            (self.library.vtable.apply)(self.handle, command.as_ptr(), out)
        })?;
        answers::apply_report(self.calls(), &text)
    }

    pub(crate) fn evaluate(&mut self) -> Result<Evaluation, ExecutorError> {
        // SAFETY: a live handle and out pointer.
        let text = self.calls().call("evaluate", |out| unsafe {
            (self.library.vtable.evaluate)(self.handle, out)
        })?;
        answers::evaluation(self.calls(), &text)
    }

    pub(crate) fn collision_boxes(&mut self) -> Result<Vec<SceneBox>, ExecutorError> {
        // SAFETY: a live handle and out pointer.
        let text = self.calls().call("collision_boxes", |out| unsafe {
            (self.library.vtable.collision_boxes)(self.handle, out)
        })?;
        answers::scene_boxes(self.calls(), &text)
    }

    pub(crate) fn grasp_hint(&mut self, pick: [f64; 3]) -> Result<GraspPose, ExecutorError> {
        // SAFETY: a live handle; `pick` holds the 3 doubles the header names.
        let text = self.calls().call("grasp_hint", |out| unsafe {
            (self.library.vtable.grasp_hint)(self.handle, pick.as_ptr(), out)
        })?;
        answers::grasp(self.calls(), &text)
    }
}

impl Drop for WorldInstance {
    fn drop(&mut self) {
        // SAFETY: the handle came from `create` and is destroyed exactly once.
        unsafe { (self.library.vtable.destroy)(self.handle) };
    }
}

/// A world living in a plugin, behind the same [`World`] trait as a
/// built-in one. Commands are checked (`Command::validate`, and the kind
/// against the description) before they cross; everything the world
/// returns is checked after. `collision_boxes` and `grasp_hint` are only
/// called when the description lists their capability.
pub struct PluginWorld {
    instance: WorldInstance,
    description: WorldDescription,
}

impl PluginWorld {
    /// Loads the plugin at `path` (pinned to `sha256` if given) and creates
    /// a world from `config`.
    pub fn open(
        path: &Path,
        sha256: Option<&str>,
        config: &serde_json::Value,
    ) -> Result<Self, ExecutorError> {
        WorldLibrary::load(path, sha256)?.create(config)
    }

    /// The library this world lives in.
    pub fn library(&self) -> &WorldLibrary {
        &self.instance.library
    }

    fn offers(&self, capability: &'static str) -> Result<(), ExecutorError> {
        if self
            .description
            .capabilities
            .iter()
            .any(|c| c == capability)
        {
            Ok(())
        } else {
            Err(ExecutorError::NotOffered {
                world: self.description.name.clone(),
                what: capability,
            })
        }
    }
}

impl World for PluginWorld {
    fn describe(&self) -> WorldDescription {
        self.description.clone()
    }

    fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutorError> {
        self.instance.reset(episode)
    }

    fn observe(&mut self) -> Result<Observation, ExecutorError> {
        self.instance.observe()
    }

    fn apply(&mut self, command: &Command) -> Result<ApplyReport, ExecutorError> {
        command
            .validate()
            .map_err(|e| ExecutorError::InvalidRequest(e.to_string()))?;
        if !self.description.commands.contains(&command.kind()) {
            return Err(ExecutorError::InvalidRequest(format!(
                "world `{}` does not accept `{}` commands (it accepts {:?})",
                self.description.name,
                command.kind(),
                self.description.commands
            )));
        }
        self.instance.apply_unchecked(command)
    }

    fn evaluate(&mut self) -> Result<Evaluation, ExecutorError> {
        self.instance.evaluate()
    }

    fn collision_boxes(&mut self) -> Result<Vec<SceneBox>, ExecutorError> {
        self.offers(COLLISION_BOXES)?;
        self.instance.collision_boxes()
    }

    fn grasp_hint(&mut self, pick: [f64; 3]) -> Result<GraspPose, ExecutorError> {
        self.offers(GRASP_HINT)?;
        if let Some(v) = pick.iter().find(|v| !v.is_finite()) {
            return Err(ExecutorError::InvalidRequest(format!(
                "grasp_hint pick point holds {v}"
            )));
        }
        self.instance.grasp_hint(pick)
    }
}
