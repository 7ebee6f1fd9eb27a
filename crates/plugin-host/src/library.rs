//! One loader for both plugin kinds: [`Library`] and [`Instance`], generic
//! over the kind's C ABI ([`PluginAbi`]: its symbols, version and vtable).
//! The executor and world modules add only what differs: their calls.

use std::ffi::{CString, c_char, c_void};
use std::path::{Path, PathBuf};
use std::ptr;

use pvla_execution::ExecutionError;
use pvla_execution::abi::{self, CreateFn, DestroyFn, FreeStringFn};

use crate::{Calls, Opened, object_config};

/// What tells one plugin kind's C ABI from the other's.
pub trait PluginAbi: 'static {
    /// The Rust name of the kind's library type, for `Debug`.
    const LIBRARY: &'static str;
    /// The exported version function, e.g. `pvla_executor_abi_version`.
    const VERSION_SYMBOL: &'static str;
    /// The exported vtable function, e.g. `pvla_executor_vtable`.
    const VTABLE_SYMBOL: &'static str;
    /// The version this host speaks.
    const VERSION: u32;
    /// The `#[repr(C)]` vtable the header declares.
    type Vtable: 'static;
    /// The vtable's entries, every one checked non-NULL.
    type Entries: Copy;

    /// The error for a plugin speaking version `plugin`.
    fn mismatch(path: PathBuf, plugin: u32) -> ExecutionError;
    /// The entries of `table`; `null(name)` is the error for a NULL entry.
    fn entries(
        table: &Self::Vtable,
        null: &dyn Fn(&str) -> ExecutionError,
    ) -> Result<Self::Entries, ExecutionError>;
    fn create(entries: &Self::Entries) -> CreateFn;
    fn destroy(entries: &Self::Entries) -> DestroyFn;
    fn free_string(entries: &Self::Entries) -> FreeStringFn;
}

/// A loaded, version-checked plugin of kind `A`. Cheap to clone; the
/// library behind it stays loaded for the life of the process.
pub struct Library<A: PluginAbi> {
    pub(crate) calls: Calls,
    sha256: String,
    abi_version: u32,
    pub(crate) entries: A::Entries,
}

impl<A: PluginAbi> Clone for Library<A> {
    fn clone(&self) -> Self {
        Library {
            calls: self.calls.clone(),
            sha256: self.sha256.clone(),
            abi_version: self.abi_version,
            entries: self.entries,
        }
    }
}

impl<A: PluginAbi> std::fmt::Debug for Library<A> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct(A::LIBRARY)
            .field("path", &self.calls.path)
            .field("sha256", &self.sha256)
            .field("abi_version", &self.abi_version)
            .finish_non_exhaustive()
    }
}

impl<A: PluginAbi> Library<A> {
    /// Loads the plugin at `path`. With `expected_sha256` (64 hex digits,
    /// any case), a file with another hash is refused before it is opened;
    /// the version is read and compared before the vtable is touched.
    pub fn load(path: &Path, expected_sha256: Option<&str>) -> Result<Self, ExecutionError> {
        let opened = Opened::open(path, expected_sha256)?;
        let abi_version = opened.abi_version(A::VERSION_SYMBOL)?;
        if abi_version != A::VERSION {
            return Err(A::mismatch(opened.path, abi_version));
        }
        // SAFETY: the version matched, so the vtable has this layout.
        let table: &A::Vtable = unsafe { opened.vtable(A::VTABLE_SYMBOL) }?;
        let null = |name: &str| ExecutionError::PluginProtocol {
            path: opened.path.clone(),
            function: A::VTABLE_SYMBOL,
            message: format!("vtable entry `{name}` is NULL"),
        };
        let entries = A::entries(table, &null)?;
        Ok(Library {
            calls: Calls {
                path: opened.path,
                free_string: A::free_string(&entries),
            },
            sha256: opened.sha256,
            abi_version,
            entries,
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

    /// What the plugin's version function returned.
    pub fn abi_version(&self) -> u32 {
        self.abi_version
    }

    /// Checks `config` is a JSON object and calls the plugin's `create`.
    pub(crate) fn instantiate_checked(
        &self,
        config: &serde_json::Value,
    ) -> Result<Instance<A>, ExecutionError> {
        object_config(config, self.path())?;
        self.instantiate(&config.to_string())
    }

    /// Calls the plugin's `create` with `config_json` as given, with none of
    /// the host's checks (the conformance suite sends it invalid configs).
    pub fn instantiate(&self, config_json: &str) -> Result<Instance<A>, ExecutionError> {
        let config = CString::new(config_json).map_err(|_| {
            ExecutionError::InvalidConfig(format!("config {config_json:?} contains a NUL byte"))
        })?;
        let mut handle: *mut c_void = ptr::null_mut();
        let mut error: *mut c_char = ptr::null_mut();
        // SAFETY: both out pointers point to live locals; the config string
        // outlives the call.
        let status =
            unsafe { (A::create(&self.entries))(config.as_ptr(), &mut handle, &mut error) };
        if status == abi::PVLA_STATUS_OK {
            // A plugin may set an (ignored) message on success; it is still ours to free.
            self.calls.discard(error);
            if handle.is_null() {
                return Err(self
                    .calls
                    .protocol("create", "returned PVLA_STATUS_OK and a NULL handle"));
            }
            return Ok(Instance {
                library: self.clone(),
                handle,
            });
        }
        let message = self.calls.take_string("create", error)?;
        Err(self.calls.status_error("create", status, message))
    }
}

/// One handle inside a plugin, destroyed on drop. Calls are sent as given;
/// the kind's wrapper (`PluginExecutor`, `PluginWorld`) adds the host's
/// checks.
pub struct Instance<A: PluginAbi> {
    pub(crate) library: Library<A>,
    pub(crate) handle: *mut c_void,
}

// SAFETY: the ABIs let a handle move between threads as long as one thread
// uses it at a time. `Instance` is not `Sync`, so a `&self` call and a
// `&mut self` call can never overlap on two threads.
unsafe impl<A: PluginAbi> Send for Instance<A> {}

impl<A: PluginAbi> Instance<A> {
    /// The library this handle lives in.
    pub fn library(&self) -> &Library<A> {
        &self.library
    }

    pub(crate) fn calls(&self) -> &Calls {
        &self.library.calls
    }
}

impl<A: PluginAbi> Drop for Instance<A> {
    fn drop(&mut self) {
        // SAFETY: the handle came from `create` and is destroyed exactly once.
        unsafe { (A::destroy(&self.library.entries))(self.handle) };
    }
}
