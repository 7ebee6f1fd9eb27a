//! The plugin host: loads executor and world plugins and drives them through
//! their C ABIs. One generic loader, [`Library`] and [`Instance`] over a
//! kind's [`PluginAbi`], serves both kinds: [`PluginLibrary`] /
//! [`PluginExecutor`] for `pvla_executor.h`, [`WorldLibrary`] /
//! [`PluginWorld`] for `pvla_world.h`. The wrappers implement
//! `pvla_execution`'s `Executor` and `World` and add the host's checks;
//! [`PluginInstance`] and [`WorldInstance`] send calls as given, for the
//! conformance suite.
//!
//! Loading is ordered so that nothing of an incompatible plugin is trusted:
//! the file is hashed (and compared with the pin, if any), opened, its
//! `pvla_*_abi_version()` is read and compared, and only then is the vtable
//! function called and every entry checked for NULL. Descriptions must carry
//! `"schema_version": 2` ([`pvla_interface::EXECUTION_SCHEMA_VERSION`]).
//!
//! A loaded library is never unloaded: its `libloading::Library` is leaked on purpose.
//! Unloading is unsound for plugins because code outside the host's control
//! may still point into the library after `dlclose` (thread-local
//! destructors and threads the plugin started, `atexit` handlers, function
//! pointers handed to other libraries, the Rust std of a Rust plugin), and a
//! stale pointer into unmapped code is a crash at an arbitrary later time.
//! Leaking makes every `&'static` that points into it (the vtable) true.

mod answers;
mod executor;
mod library;
mod world;

use std::ffi::{CStr, CString, c_char};
use std::fs;
use std::path::{Path, PathBuf};
use std::ptr;

use pvla_interface::EXECUTION_SCHEMA_VERSION;
use serde::de::DeserializeOwned;
use sha2::{Digest, Sha256};

use pvla_execution::abi::{self, AbiVersionFn, FreeStringFn};
use pvla_execution::{ExecutionError, SCHEMA_VERSION_KEY};

pub use executor::{ExecutorAbi, PluginExecutor, PluginInstance, PluginLibrary};
pub use library::{Instance, Library, PluginAbi};
pub use world::{PluginWorld, WorldAbi, WorldInstance, WorldLibrary};

/// How much of a malformed reply an error message shows.
const SHOWN_REPLY_CHARS: usize = 240;

/// The lowercase hex sha256 of a file's contents.
pub fn file_sha256(path: &Path) -> Result<String, ExecutionError> {
    let bytes = fs::read(path).map_err(|e| ExecutionError::PluginLoad {
        path: path.to_path_buf(),
        message: format!("cannot read the file: {e}"),
    })?;
    Ok(Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

/// A shared library opened (after its hash was checked) and leaked.
pub struct Opened {
    pub path: PathBuf,
    pub sha256: String,
    library: &'static libloading::Library,
}

impl Opened {
    /// Hashes, pins and opens the library at `path`. With `expected_sha256`
    /// (64 hex digits, any case), a file with another hash is refused before
    /// it is opened.
    ///
    /// The hash is taken from the file's bytes just before `dlopen`; a file
    /// swapped in between is not detected, so pinning protects against a
    /// wrong or stale file, not against an attacker who can write to it.
    pub fn open(path: &Path, expected_sha256: Option<&str>) -> Result<Self, ExecutionError> {
        let load_error = |message: String| ExecutionError::PluginLoad {
            path: path.to_path_buf(),
            message,
        };
        if let Some(expected) = expected_sha256
            && (expected.len() != 64 || !expected.chars().all(|c| c.is_ascii_hexdigit()))
        {
            return Err(ExecutionError::InvalidConfig(format!(
                "sha256 pin {expected:?} for `{}` is not 64 hex digits",
                path.display()
            )));
        }
        // An absolute path keeps dlopen from searching LD_LIBRARY_PATH for a
        // bare file name, so the file hashed is the file loaded.
        let path = fs::canonicalize(path).map_err(|e| load_error(format!("{e}")))?;
        let sha256 = file_sha256(&path)?;
        if let Some(expected) = expected_sha256
            && !expected.eq_ignore_ascii_case(&sha256)
        {
            return Err(ExecutionError::HashMismatch {
                path,
                expected: expected.to_ascii_lowercase(),
                actual: sha256,
            });
        }
        // SAFETY: opening a library runs its initialisers; loading a plugin
        // means trusting its code, which is what the pin is for.
        let library =
            unsafe { libloading::Library::new(&path) }.map_err(|e| load_error(with_sources(&e)))?;
        let library: &'static libloading::Library = Box::leak(Box::new(library));
        Ok(Opened {
            path,
            sha256,
            library,
        })
    }

    /// Whether the library exports `symbol`, without calling it.
    pub fn exports(&self, symbol: &str) -> bool {
        // SAFETY: the symbol is only looked up, never called or read, so the
        // pointee type `u8` is never used: only whether the address exists.
        unsafe { self.library.get::<*const u8>(symbol.as_bytes()) }.is_ok()
    }

    fn symbol_error(&self, symbol: &str, e: libloading::Error) -> ExecutionError {
        ExecutionError::MissingSymbol {
            path: self.path.clone(),
            symbol: symbol.to_string(),
            message: e.to_string(),
        }
    }

    /// Calls the version function `symbol`.
    pub fn abi_version(&self, symbol: &str) -> Result<u32, ExecutionError> {
        // SAFETY: the symbol is declared in the headers with this signature;
        // the library is never unloaded, so the function stays valid.
        unsafe {
            let version: libloading::Symbol<AbiVersionFn> = self
                .library
                .get(symbol.as_bytes())
                .map_err(|e| self.symbol_error(symbol, e))?;
            Ok(version())
        }
    }

    /// Calls the vtable function `symbol` and returns the table.
    ///
    /// # Safety
    /// `T` must be the vtable type the header declares for `symbol`, and the
    /// version must have been checked.
    pub unsafe fn vtable<T>(&self, symbol: &'static str) -> Result<&'static T, ExecutionError> {
        // SAFETY: by the caller's contract the function returns `*const T`.
        let table: *const T = unsafe {
            let f: libloading::Symbol<unsafe extern "C" fn() -> *const T> = self
                .library
                .get(symbol.as_bytes())
                .map_err(|e| self.symbol_error(symbol, e))?;
            f()
        };
        // SAFETY: the plugin promises a pointer to a vtable that lives as long
        // as the library, which is forever.
        unsafe { table.as_ref() }.ok_or_else(|| ExecutionError::PluginProtocol {
            path: self.path.clone(),
            function: symbol,
            message: "returned NULL".into(),
        })
    }
}

/// What every call into a plugin needs: where errors point, and how the
/// plugin's strings are released.
#[derive(Clone)]
pub(crate) struct Calls {
    pub(crate) path: PathBuf,
    pub(crate) free_string: FreeStringFn,
}

impl Calls {
    pub(crate) fn protocol(
        &self,
        function: &'static str,
        message: impl Into<String>,
    ) -> ExecutionError {
        ExecutionError::PluginProtocol {
            path: self.path.clone(),
            function,
            message: message.into(),
        }
    }

    /// Frees a string the plugin returned that is not needed (a message set
    /// on success); NULL is ignored.
    pub(crate) fn discard(&self, s: *mut c_char) {
        if !s.is_null() {
            // SAFETY: a string the plugin returned, freed by the plugin.
            unsafe { (self.free_string)(s) };
        }
    }

    /// Copies out and frees a string the plugin returned.
    pub(crate) fn take_string(
        &self,
        function: &'static str,
        s: *mut c_char,
    ) -> Result<String, ExecutionError> {
        if s.is_null() {
            return Err(self.protocol(function, "returned a NULL string"));
        }
        // SAFETY: the plugin returned a NUL-terminated string it owns; it is
        // copied before the plugin frees it.
        let bytes = unsafe { CStr::from_ptr(s) }.to_bytes().to_vec();
        // SAFETY: returned through an out parameter, so the plugin's to free.
        unsafe { (self.free_string)(s) };
        String::from_utf8(bytes).map_err(|e| {
            let text = String::from_utf8_lossy(e.as_bytes()).into_owned();
            self.protocol(
                function,
                format!("returned invalid UTF-8: {}", truncate(&text)),
            )
        })
    }

    /// The error for a non-OK status, carrying the plugin's own message.
    pub(crate) fn status_error(
        &self,
        function: &'static str,
        status: i32,
        message: String,
    ) -> ExecutionError {
        let plugin = self.path.display();
        match status {
            abi::PVLA_STATUS_INVALID_CONFIG => {
                ExecutionError::InvalidConfig(format!("plugin `{plugin}`: {message}"))
            }
            abi::PVLA_STATUS_INVALID_REQUEST => {
                ExecutionError::InvalidRequest(format!("plugin `{plugin}`: {message}"))
            }
            abi::PVLA_STATUS_INTERNAL => ExecutionError::Internal {
                executor: plugin.to_string(),
                message,
            },
            other => self.protocol(
                function,
                format!("returned unknown status {other} with message {message:?}"),
            ),
        }
    }

    /// The result of a call that reported `status` with `message` through an
    /// error or out parameter: `Ok(message)` on OK, else the status's error.
    pub(crate) fn finish(
        &self,
        function: &'static str,
        status: i32,
        message: *mut c_char,
    ) -> Result<String, ExecutionError> {
        if status != abi::PVLA_STATUS_OK && message.is_null() {
            return Err(self.protocol(
                function,
                format!("returned status {status} without an error message"),
            ));
        }
        let text = self.take_string(function, message)?;
        if status == abi::PVLA_STATUS_OK {
            Ok(text)
        } else {
            Err(self.status_error(function, status, text))
        }
    }

    /// Runs a call that reports through `char **out`: on OK the JSON text,
    /// otherwise the error the status and message say.
    pub(crate) fn call(
        &self,
        function: &'static str,
        f: impl FnOnce(*mut *mut c_char) -> i32,
    ) -> Result<String, ExecutionError> {
        let mut out: *mut c_char = ptr::null_mut();
        let status = f(&mut out);
        self.finish(function, status, out)
    }

    pub(crate) fn parse<T: DeserializeOwned>(
        &self,
        function: &'static str,
        what: &str,
        text: &str,
    ) -> Result<T, ExecutionError> {
        serde_json::from_str(text).map_err(|e| {
            self.protocol(
                function,
                format!("returned JSON that is not {what} ({e}): {}", truncate(text)),
            )
        })
    }

    /// Parses a description, refusing one whose `schema_version` is not
    /// this host's.
    pub(crate) fn parse_description<T: DeserializeOwned>(
        &self,
        what: &str,
        text: &str,
    ) -> Result<T, ExecutionError> {
        let value: serde_json::Value = self.parse("describe", what, text)?;
        let version = value.get(SCHEMA_VERSION_KEY);
        if version.and_then(serde_json::Value::as_u64) != Some(u64::from(EXECUTION_SCHEMA_VERSION))
        {
            return Err(ExecutionError::SchemaMismatch {
                path: self.path.clone(),
                function: "describe",
                plugin: version.map_or_else(|| "none".to_string(), |v| v.to_string()),
                host: EXECUTION_SCHEMA_VERSION,
            });
        }
        self.parse("describe", what, text)
    }
}

/// `text` cut to [`SHOWN_REPLY_CHARS`] characters, quoted, with its full length
/// when cut.
pub(crate) fn truncate(text: &str) -> String {
    match text.char_indices().nth(SHOWN_REPLY_CHARS) {
        Some((end, _)) => format!("{:?}... ({} bytes in all)", &text[..end], text.len()),
        None => format!("{text:?}"),
    }
}

pub(crate) fn json_cstring<T: serde::Serialize>(value: &T) -> Result<CString, ExecutionError> {
    let json = serde_json::to_string(value).map_err(|e| {
        ExecutionError::InvalidRequest(format!("cannot encode the request as JSON: {e}"))
    })?;
    // serde_json escapes control characters, so the JSON has no NUL byte.
    CString::new(json).map_err(|e| ExecutionError::InvalidRequest(e.to_string()))
}

/// Refuses a config that is not a JSON object.
pub(crate) fn object_config(config: &serde_json::Value, path: &Path) -> Result<(), ExecutionError> {
    if !config.is_object() {
        return Err(ExecutionError::InvalidConfig(format!(
            "the config of plugin `{}` must be a table, got {config}",
            path.display()
        )));
    }
    Ok(())
}

/// An error and its chain of sources in one line: libloading says "dlopen
/// failed" and keeps the system's reason (missing file, wrong ELF class,
/// undefined symbol) as the source.
fn with_sources(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(s) = source {
        let part = s.to_string();
        if !text.contains(&part) {
            text.push_str(": ");
            text.push_str(&part);
        }
        source = s.source();
    }
    text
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
