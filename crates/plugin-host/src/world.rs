//! World plugins (`pvla_world.h`): [`WorldLibrary`] and [`PluginWorld`].

use std::ffi::c_char;
use std::path::{Path, PathBuf};
use std::ptr;
use std::slice;

use pvla_interface::{
    ApplyReport, Command, DepthImage, EpisodeSpec, Evaluation, GraspPose, Observation, RgbImage,
    SceneBox, WorldDescription,
};

use crate::library::{Instance, Library, PluginAbi};
use crate::{answers, json_cstring};
use pvla_execution::abi::{
    self, CreateFn, DescribeFn, DestroyFn, FreeStringFn, ObservationMeta, PvlaObservationOut,
    PvlaWorldVtable, WorldApplyFn, WorldGraspHintFn, WorldObserveFn, WorldQueryFn, WorldResetFn,
};
use pvla_execution::{COLLISION_BOXES, ExecutionError, GRASP_HINT, World, validate_observation};

/// The entries of a loaded world plugin's vtable, every one checked non-NULL.
#[derive(Clone, Copy)]
pub struct WorldEntries {
    create: CreateFn,
    describe: DescribeFn,
    reset: WorldResetFn,
    observe: WorldObserveFn,
    apply: WorldApplyFn,
    evaluate: WorldQueryFn,
    collision_boxes: WorldQueryFn,
    grasp_hint: WorldGraspHintFn,
    destroy: DestroyFn,
    free_string: FreeStringFn,
}

/// The world ABI (`pvla_world.h`).
pub struct WorldAbi;

impl PluginAbi for WorldAbi {
    const LIBRARY: &'static str = "WorldLibrary";
    const VERSION_SYMBOL: &'static str = abi::WORLD_ABI_VERSION_SYMBOL;
    const VTABLE_SYMBOL: &'static str = abi::WORLD_VTABLE_SYMBOL;
    const VERSION: u32 = abi::PVLA_WORLD_ABI_VERSION;
    type Vtable = PvlaWorldVtable;
    type Entries = WorldEntries;

    fn mismatch(path: PathBuf, plugin: u32) -> ExecutionError {
        ExecutionError::WorldAbiMismatch {
            path,
            plugin,
            host: Self::VERSION,
        }
    }

    fn entries(
        table: &PvlaWorldVtable,
        null: &dyn Fn(&str) -> ExecutionError,
    ) -> Result<WorldEntries, ExecutionError> {
        Ok(WorldEntries {
            create: table.create.ok_or_else(|| null("create"))?,
            describe: table.describe.ok_or_else(|| null("describe"))?,
            reset: table.reset.ok_or_else(|| null("reset"))?,
            observe: table.observe.ok_or_else(|| null("observe"))?,
            apply: table.apply.ok_or_else(|| null("apply"))?,
            evaluate: table.evaluate.ok_or_else(|| null("evaluate"))?,
            collision_boxes: table
                .collision_boxes
                .ok_or_else(|| null("collision_boxes"))?,
            grasp_hint: table.grasp_hint.ok_or_else(|| null("grasp_hint"))?,
            destroy: table.destroy.ok_or_else(|| null("destroy"))?,
            free_string: table.free_string.ok_or_else(|| null("free_string"))?,
        })
    }

    fn create(entries: &WorldEntries) -> CreateFn {
        entries.create
    }

    fn destroy(entries: &WorldEntries) -> DestroyFn {
        entries.destroy
    }

    fn free_string(entries: &WorldEntries) -> FreeStringFn {
        entries.free_string
    }
}

/// A loaded, version-checked world plugin.
pub type WorldLibrary = Library<WorldAbi>;

/// One world handle inside a plugin. Commands are sent as given;
/// [`PluginWorld`] adds the host's command checks.
pub type WorldInstance = Instance<WorldAbi>;

impl WorldLibrary {
    /// Creates a world from its pipeline `config` table and reads its description.
    pub fn create(&self, config: &serde_json::Value) -> Result<PluginWorld, ExecutionError> {
        let instance = self.instantiate_checked(config)?;
        let description = instance.describe()?;
        Ok(PluginWorld {
            instance,
            description,
        })
    }
}

impl WorldInstance {
    pub fn describe(&self) -> Result<WorldDescription, ExecutionError> {
        // SAFETY: a live handle and out pointer.
        let text = self.calls().call("describe", |out| unsafe {
            (self.library.entries.describe)(self.handle, out)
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
    ) -> Result<Observation, ExecutionError> {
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

    pub fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutionError> {
        let episode = json_cstring(episode)?;
        let mut out = PvlaObservationOut::empty();
        let mut error: *mut c_char = ptr::null_mut();
        // SAFETY: a live handle, live out pointers, the episode outlives the call.
        let status = unsafe {
            (self.library.entries.reset)(self.handle, episode.as_ptr(), &mut out, &mut error)
        };
        self.observation("reset", status, out, error)
    }

    pub fn observe(&mut self) -> Result<Observation, ExecutionError> {
        let mut out = PvlaObservationOut::empty();
        let mut error: *mut c_char = ptr::null_mut();
        // SAFETY: a live handle and live out pointers.
        let status = unsafe { (self.library.entries.observe)(self.handle, &mut out, &mut error) };
        self.observation("observe", status, out, error)
    }

    /// Sends `command` without the host's checks; the report is validated.
    pub fn apply_unchecked(&mut self, command: &Command) -> Result<ApplyReport, ExecutionError> {
        let command = json_cstring(command)?;
        // SAFETY: a live handle; the command outlives the call.
        let text = self.calls().call("apply", |out| unsafe {
            (self.library.entries.apply)(self.handle, command.as_ptr(), out)
        })?;
        answers::apply_report(self.calls(), &text)
    }

    pub fn evaluate(&mut self) -> Result<Evaluation, ExecutionError> {
        // SAFETY: a live handle and out pointer.
        let text = self.calls().call("evaluate", |out| unsafe {
            (self.library.entries.evaluate)(self.handle, out)
        })?;
        answers::evaluation(self.calls(), &text)
    }

    pub fn collision_boxes(&mut self) -> Result<Vec<SceneBox>, ExecutionError> {
        // SAFETY: a live handle and out pointer.
        let text = self.calls().call("collision_boxes", |out| unsafe {
            (self.library.entries.collision_boxes)(self.handle, out)
        })?;
        answers::scene_boxes(self.calls(), &text)
    }

    pub fn grasp_hint(&mut self, pick: [f64; 3]) -> Result<GraspPose, ExecutionError> {
        // SAFETY: a live handle; `pick` holds the 3 doubles the header names.
        let text = self.calls().call("grasp_hint", |out| unsafe {
            (self.library.entries.grasp_hint)(self.handle, pick.as_ptr(), out)
        })?;
        answers::grasp(self.calls(), &text)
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
    ) -> Result<Self, ExecutionError> {
        WorldLibrary::load(path, sha256)?.create(config)
    }

    /// The library this world lives in.
    pub fn library(&self) -> &WorldLibrary {
        &self.instance.library
    }

    fn offers(&self, capability: &'static str) -> Result<(), ExecutionError> {
        if self
            .description
            .capabilities
            .iter()
            .any(|c| c == capability)
        {
            Ok(())
        } else {
            Err(ExecutionError::NotOffered {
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

    fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutionError> {
        self.instance.reset(episode)
    }

    fn observe(&mut self) -> Result<Observation, ExecutionError> {
        self.instance.observe()
    }

    fn apply(&mut self, command: &Command) -> Result<ApplyReport, ExecutionError> {
        command
            .validate()
            .map_err(|e| ExecutionError::InvalidRequest(e.to_string()))?;
        if !self.description.commands.contains(&command.kind()) {
            return Err(ExecutionError::InvalidRequest(format!(
                "world `{}` does not accept `{}` commands (it accepts {:?})",
                self.description.name,
                command.kind(),
                self.description.commands
            )));
        }
        self.instance.apply_unchecked(command)
    }

    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError> {
        self.instance.evaluate()
    }

    fn collision_boxes(&mut self) -> Result<Vec<SceneBox>, ExecutionError> {
        self.offers(COLLISION_BOXES)?;
        self.instance.collision_boxes()
    }

    fn grasp_hint(&mut self, pick: [f64; 3]) -> Result<GraspPose, ExecutionError> {
        self.offers(GRASP_HINT)?;
        if let Some(v) = pick.iter().find(|v| !v.is_finite()) {
            return Err(ExecutionError::InvalidRequest(format!(
                "grasp_hint pick point holds {v}"
            )));
        }
        self.instance.grasp_hint(pick)
    }
}
