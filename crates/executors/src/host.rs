//! The plugin host: loads an executor plugin and drives it through the C ABI.
//!
//! Loading is ordered so that nothing of an incompatible plugin is trusted:
//! the file is hashed (and compared with the pin, if any), opened, its
//! `pvla_executor_abi_version()` is read and compared, and only then is
//! `pvla_executor_vtable()` called and every entry checked for NULL.
//!
//! A loaded library is never unloaded: its `Library` is leaked on purpose.
//! Unloading is unsound for executor plugins because code outside the host's
//! control may still point into the library after `dlclose` (thread-local
//! destructors and threads the plugin started, `atexit` handlers, function
//! pointers handed to other libraries, the Rust std of a Rust plugin), and a
//! stale pointer into unmapped code is a crash at an arbitrary later time.
//! Leaking makes every `&'static` that points into it (the vtable) true.

use std::ffi::{CStr, CString, c_char, c_void};
use std::fs;
use std::path::{Path, PathBuf};
use std::ptr;

use libloading::Library;
use pvla_contracts::{
    EpisodeSpec, EpisodeStart, ExecuteOutcome, ExecuteRequest, ExecutorDescription,
};
use serde::de::DeserializeOwned;
use sha2::{Digest, Sha256};

use crate::abi::{
    self, AbiVersionFn, CreateFn, DescribeFn, DestroyFn, ExecuteFn, FreeStringFn,
    PvlaExecuteRequest, PvlaExecutorVtable, PvlaSlotTarget, ResetFn, VtableFn,
};
use crate::{Executor, ExecutorError, validate_outcome, validate_request};

/// How much of a malformed reply an error message shows.
const SHOWN_REPLY_CHARS: usize = 240;

/// The vtable of a loaded plugin, every entry checked non-NULL.
#[derive(Clone, Copy)]
struct Vtable {
    create: CreateFn,
    describe: DescribeFn,
    reset: ResetFn,
    execute: ExecuteFn,
    destroy: DestroyFn,
    free_string: FreeStringFn,
}

/// A loaded, version-checked executor plugin. Cheap to clone; the library
/// behind it stays loaded for the life of the process.
#[derive(Clone)]
pub struct PluginLibrary {
    path: PathBuf,
    sha256: String,
    abi_version: u32,
    vtable: Vtable,
}

impl std::fmt::Debug for PluginLibrary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PluginLibrary")
            .field("path", &self.path)
            .field("sha256", &self.sha256)
            .field("abi_version", &self.abi_version)
            .finish_non_exhaustive()
    }
}

/// The lowercase hex sha256 of a file's contents.
pub fn file_sha256(path: &Path) -> Result<String, ExecutorError> {
    let bytes = fs::read(path).map_err(|e| ExecutorError::PluginLoad {
        path: path.to_path_buf(),
        message: format!("cannot read the file: {e}"),
    })?;
    Ok(Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

impl PluginLibrary {
    /// Loads the plugin at `path`. With `expected_sha256` (64 hex digits, any
    /// case), a file with another hash is refused before it is opened.
    ///
    /// The hash is taken from the file's bytes just before `dlopen`; a file
    /// swapped in between is not detected, so pinning protects against a
    /// wrong or stale file, not against an attacker who can write to it.
    pub fn load(path: &Path, expected_sha256: Option<&str>) -> Result<Self, ExecutorError> {
        let load_error = |message: String| ExecutorError::PluginLoad {
            path: path.to_path_buf(),
            message,
        };
        if let Some(expected) = expected_sha256
            && (expected.len() != 64 || !expected.chars().all(|c| c.is_ascii_hexdigit()))
        {
            return Err(ExecutorError::InvalidConfig(format!(
                "sha256 pin {expected:?} for `{}` is not 64 hex digits",
                path.display()
            )));
        }
        // An absolute path keeps dlopen from searching LD_LIBRARY_PATH for a
        // bare file name, so the file hashed is the file loaded.
        let path = &fs::canonicalize(path).map_err(|e| load_error(format!("{e}")))?;
        let sha256 = file_sha256(path)?;
        if let Some(expected) = expected_sha256
            && !expected.eq_ignore_ascii_case(&sha256)
        {
            return Err(ExecutorError::HashMismatch {
                path: path.clone(),
                expected: expected.to_ascii_lowercase(),
                actual: sha256,
            });
        }
        // SAFETY: opening a library runs its initialisers; loading a plugin
        // means trusting its code, which is what the pin is for.
        let library = unsafe { Library::new(path) }.map_err(|e| load_error(e.to_string()))?;
        let library: &'static Library = Box::leak(Box::new(library));

        let symbol_error = |symbol: &str, e: libloading::Error| ExecutorError::MissingSymbol {
            path: path.clone(),
            symbol: symbol.to_string(),
            message: e.to_string(),
        };
        // SAFETY: the symbol is declared in the header with this signature;
        // the library is never unloaded, so the function stays valid.
        let abi_version = unsafe {
            let version: libloading::Symbol<AbiVersionFn> = library
                .get(abi::ABI_VERSION_SYMBOL.as_bytes())
                .map_err(|e| symbol_error(abi::ABI_VERSION_SYMBOL, e))?;
            version()
        };
        if abi_version != abi::PVLA_EXECUTOR_ABI_VERSION {
            return Err(ExecutorError::AbiMismatch {
                path: path.clone(),
                plugin: abi_version,
                host: abi::PVLA_EXECUTOR_ABI_VERSION,
            });
        }
        // SAFETY: as above; the version matched, so the vtable has the
        // layout of `PvlaExecutorVtable`.
        let table: *const PvlaExecutorVtable = unsafe {
            let vtable: libloading::Symbol<VtableFn> =
                library
                    .get(abi::VTABLE_SYMBOL.as_bytes())
                    .map_err(|e| symbol_error(abi::VTABLE_SYMBOL, e))?;
            vtable()
        };
        let protocol = |message: String| ExecutorError::PluginProtocol {
            path: path.clone(),
            function: abi::VTABLE_SYMBOL,
            message,
        };
        // SAFETY: the plugin promises a pointer to a vtable that lives as long
        // as the library, which is forever.
        let table = unsafe { table.as_ref() }.ok_or_else(|| protocol("returned NULL".into()))?;
        let entry = |name: &str| protocol(format!("vtable entry `{name}` is NULL"));
        let vtable = Vtable {
            create: table.create.ok_or_else(|| entry("create"))?,
            describe: table.describe.ok_or_else(|| entry("describe"))?,
            reset: table.reset.ok_or_else(|| entry("reset"))?,
            execute: table.execute.ok_or_else(|| entry("execute"))?,
            destroy: table.destroy.ok_or_else(|| entry("destroy"))?,
            free_string: table.free_string.ok_or_else(|| entry("free_string"))?,
        };
        Ok(PluginLibrary {
            path: path.clone(),
            sha256,
            abi_version,
            vtable,
        })
    }

    /// The canonical path the library was loaded from.
    pub fn path(&self) -> &Path {
        &self.path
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
        if !config.is_object() {
            return Err(ExecutorError::InvalidConfig(format!(
                "the config of plugin `{}` must be a table, got {config}",
                self.path.display()
            )));
        }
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
            if !error.is_null() {
                // SAFETY: a string the plugin returned, freed by the plugin.
                unsafe { (self.vtable.free_string)(error) };
            }
            if handle.is_null() {
                return Err(self.protocol("create", "returned PVLA_STATUS_OK and a NULL handle"));
            }
            return Ok(PluginInstance {
                library: self.clone(),
                handle,
            });
        }
        let message = self.take_string("create", error)?;
        Err(self.status_error("create", status, message))
    }

    fn protocol(&self, function: &'static str, message: impl Into<String>) -> ExecutorError {
        ExecutorError::PluginProtocol {
            path: self.path.clone(),
            function,
            message: message.into(),
        }
    }

    /// Copies out and frees a string the plugin returned.
    fn take_string(&self, function: &'static str, s: *mut c_char) -> Result<String, ExecutorError> {
        if s.is_null() {
            return Err(self.protocol(function, "returned a NULL string"));
        }
        // SAFETY: the plugin returned a NUL-terminated string it owns; it is
        // copied before the plugin frees it.
        let bytes = unsafe { CStr::from_ptr(s) }.to_bytes().to_vec();
        // SAFETY: returned through an out parameter, so the plugin's to free.
        unsafe { (self.vtable.free_string)(s) };
        String::from_utf8(bytes).map_err(|e| {
            let text = String::from_utf8_lossy(e.as_bytes()).into_owned();
            self.protocol(
                function,
                format!("returned invalid UTF-8: {}", truncate(&text)),
            )
        })
    }

    /// The error for a non-OK status, carrying the plugin's own message.
    fn status_error(&self, function: &'static str, status: i32, message: String) -> ExecutorError {
        let plugin = self.path.display();
        match status {
            abi::PVLA_STATUS_INVALID_CONFIG => {
                ExecutorError::InvalidConfig(format!("plugin `{plugin}`: {message}"))
            }
            abi::PVLA_STATUS_INVALID_REQUEST => {
                ExecutorError::InvalidRequest(format!("plugin `{plugin}`: {message}"))
            }
            abi::PVLA_STATUS_INTERNAL => ExecutorError::Internal {
                executor: plugin.to_string(),
                message,
            },
            other => self.protocol(
                function,
                format!("returned unknown status {other} with message {message:?}"),
            ),
        }
    }

    /// Runs a call that reports through `char **out`: on OK the JSON text,
    /// otherwise the error the status and message say.
    fn call(
        &self,
        function: &'static str,
        f: impl FnOnce(*mut *mut c_char) -> i32,
    ) -> Result<String, ExecutorError> {
        let mut out: *mut c_char = ptr::null_mut();
        let status = f(&mut out);
        if status != abi::PVLA_STATUS_OK && out.is_null() {
            return Err(self.protocol(
                function,
                format!("returned status {status} without an error message"),
            ));
        }
        let text = self.take_string(function, out)?;
        if status == abi::PVLA_STATUS_OK {
            Ok(text)
        } else {
            Err(self.status_error(function, status, text))
        }
    }

    fn parse<T: DeserializeOwned>(
        &self,
        function: &'static str,
        what: &str,
        text: &str,
    ) -> Result<T, ExecutorError> {
        serde_json::from_str(text).map_err(|e| {
            self.protocol(
                function,
                format!("returned JSON that is not {what} ({e}): {}", truncate(text)),
            )
        })
    }
}

/// `text` cut to [`SHOWN_REPLY_CHARS`] characters, quoted, with its full length
/// when cut.
fn truncate(text: &str) -> String {
    match text.char_indices().nth(SHOWN_REPLY_CHARS) {
        Some((end, _)) => format!("{:?}... ({} bytes in all)", &text[..end], text.len()),
        None => format!("{text:?}"),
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
        let lib = &self.library;
        // SAFETY: a live handle and a live out pointer.
        let text = lib.call("describe", |out| unsafe {
            (lib.vtable.describe)(self.handle, out)
        })?;
        let description: ExecutorDescription =
            lib.parse("describe", "an ExecutorDescription", &text)?;
        if description.name.trim().is_empty() {
            return Err(lib.protocol("describe", "returned an empty executor name"));
        }
        Ok(description)
    }

    pub(crate) fn reset(&mut self, episode: &EpisodeSpec) -> Result<EpisodeStart, ExecutorError> {
        let lib = &self.library;
        let episode = json_cstring(episode)?;
        // SAFETY: a live handle; the episode string outlives the call.
        let text = lib.call("reset", |out| unsafe {
            (lib.vtable.reset)(self.handle, episode.as_ptr(), out)
        })?;
        lib.parse("reset", "an EpisodeStart", &text)
    }

    /// Sends `request` without the host's request checks; the outcome is
    /// still parsed and validated.
    pub(crate) fn execute_unchecked(
        &mut self,
        request: &ExecuteRequest,
    ) -> Result<ExecuteOutcome, ExecutorError> {
        let lib = &self.library;
        let c_request = CRequest::new(request)?;
        // SAFETY: a live handle; every pointer in the request points into
        // `c_request` or `request`, both alive until after the call.
        let text = lib.call("execute", |out| unsafe {
            (lib.vtable.execute)(self.handle, &c_request.raw, out)
        })?;
        let outcome: ExecuteOutcome = lib.parse("execute", "an ExecuteOutcome", &text)?;
        validate_outcome(&outcome).map_err(|e| lib.protocol("execute", e.to_string()))?;
        Ok(outcome)
    }
}

impl Drop for PluginInstance {
    fn drop(&mut self) {
        // SAFETY: the handle came from `create` and is destroyed exactly once.
        unsafe { (self.library.vtable.destroy)(self.handle) };
    }
}

fn json_cstring<T: serde::Serialize>(value: &T) -> Result<CString, ExecutorError> {
    let json = serde_json::to_string(value).map_err(|e| {
        ExecutorError::InvalidRequest(format!("cannot encode the request as JSON: {e}"))
    })?;
    // serde_json escapes control characters, so the JSON has no NUL byte.
    CString::new(json).map_err(|e| ExecutorError::InvalidRequest(e.to_string()))
}

/// The C view of an [`ExecuteRequest`]: owns the strings, borrows the
/// heatmaps and trajectories from the request it was made from.
struct CRequest<'a> {
    raw: PvlaExecuteRequest,
    _targets: Vec<PvlaSlotTarget>,
    _names: Vec<CString>,
    _robot: CString,
    _scene: CString,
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
                Some(h) => (h.data.as_ptr(), h.height, h.width),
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
            });
            names.push(slot);
            names.push(head);
        }
        let robot = json_cstring(&request.robot)?;
        let scene = json_cstring(&request.scene)?;
        let raw = PvlaExecuteRequest {
            targets: targets.as_ptr(),
            target_count: targets.len(),
            robot_json: robot.as_ptr(),
            scene_json: scene.as_ptr(),
        };
        Ok(CRequest {
            raw,
            _targets: targets,
            _names: names,
            _robot: robot,
            _scene: scene,
            _request: std::marker::PhantomData,
        })
    }
}

/// An executor living in a plugin, behind the same [`Executor`] trait as a
/// built-in one. Requests are checked with [`validate_request`] before they
/// cross, outcomes with [`validate_outcome`] after.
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

    fn reset(&mut self, episode: &EpisodeSpec) -> Result<EpisodeStart, ExecutorError> {
        self.instance.reset(episode)
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteOutcome, ExecutorError> {
        validate_request(request)?;
        self.instance.execute_unchecked(request)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_replies_are_cut_at_a_character_boundary() {
        let reply = "é".repeat(SHOWN_REPLY_CHARS + 10);
        let shown = truncate(&reply);
        assert!(
            shown.ends_with(&format!("... ({} bytes in all)", reply.len())),
            "{shown}"
        );
        assert_eq!(shown.matches('é').count(), SHOWN_REPLY_CHARS);
        assert_eq!(truncate("{oops"), "\"{oops\"");
    }
}
