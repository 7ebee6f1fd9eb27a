//! What a backbone checkpoint is, as one hash: typed heads trained on a
//! frozen backbone, and the hidden states cached for them, are valid for
//! exactly the checkpoint (and settings) they were made with.
//!
//! [`checkpoint_fingerprint`] hashes every regular file under the checkpoint
//! directory (sorted by relative path: name, length and bytes) with 64-bit
//! FNV-1a, then the settings that change the hidden states besides the files
//! (the hidden layer read, the image sizing). It reads the whole checkpoint
//! once: seconds for a 3B model in a release build.

use std::io::Read;
use std::path::{Path, PathBuf};

use crate::error::{BackboneError, Result};

/// 64-bit FNV-1a, streamed.
#[derive(Debug, Clone, Copy)]
pub struct Fnv64(u64);

impl Default for Fnv64 {
    fn default() -> Self {
        Fnv64(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv64 {
    /// Mixes `bytes` in.
    pub fn update(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01B3);
        }
    }

    /// The hash so far.
    pub fn finish(self) -> u64 {
        self.0
    }
}

/// The fingerprint of the checkpoint in `dir` read with `settings`, as 16 hex digits.
pub fn checkpoint_fingerprint(dir: &Path, settings: &str) -> Result<String> {
    fn files(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
        let entries = std::fs::read_dir(dir).map_err(|e| BackboneError::io(dir, e))?;
        for entry in entries {
            let path = entry.map_err(|e| BackboneError::io(dir, e))?.path();
            if path.is_dir() {
                files(&path, out)?;
            } else if path.is_file() {
                out.push(path);
            }
        }
        Ok(())
    }
    let mut list = Vec::new();
    files(dir, &mut list)?;
    list.sort();
    let mut h = Fnv64::default();
    let mut buf = vec![0u8; 1 << 20];
    for path in &list {
        let rel = path.strip_prefix(dir).unwrap_or(path);
        h.update(rel.to_string_lossy().as_bytes());
        let mut f = std::fs::File::open(path).map_err(|e| BackboneError::io(path, e))?;
        let len = f.metadata().map_err(|e| BackboneError::io(path, e))?.len();
        h.update(&len.to_le_bytes());
        loop {
            let n = f.read(&mut buf).map_err(|e| BackboneError::io(path, e))?;
            if n == 0 {
                break;
            }
            h.update(&buf[..n]);
        }
    }
    h.update(settings.as_bytes());
    Ok(format!("{:016x}", h.finish()))
}
