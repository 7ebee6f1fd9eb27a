//! Hidden states computed once and kept on disk, so the head stages over a
//! frozen backbone (Qwen2.5-VL: Embodied-R1, NORA-1.5) run from the cache.
//!
//! A frozen backbone's output for one image and one query never changes,
//! and for a 3B model it costs a second or more per sample on a GPU (a
//! minute on two CPU cores) against milliseconds for the adapter and a head.
//! [`FeatureCache::encode`] returns the backbone's output for a training
//! sample and a query, computing it only the first time:
//!
//! * one safetensors file per (image, query), named by a 64-bit FNV-1a hash
//!   of the image's pixels and the query text (so a sample regenerated with
//!   other pixels, or asked another query, is another entry), holding
//!   `hidden` (`H_mm` [N, D]), `visual_features` (`F_vis` [C, h, w]) and
//!   `ranges` (u32 [4]: visual start and end, text start and end);
//! * `cache.json` with the fingerprint of what produced them
//!   ([`pvla_backbone::fingerprint::checkpoint_fingerprint`]: the
//!   checkpoint's files, hashed whole, and the backbone settings); a cache
//!   opened with another fingerprint is emptied first, so a changed
//!   checkpoint never feeds stale states.
//!
//! Entries are written to a temporary name and renamed, so an interrupted
//! run leaves only whole files, and a later run picks up where it stopped.

use std::cell::Cell;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use image::RgbImage;
use pvla_backbone::fingerprint::Fnv64;
use pvla_backbone::{Backbone, BackboneOutput};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainingError};

/// The manifest of a cache directory.
const MANIFEST: &str = "cache.json";

#[derive(Debug, Serialize, Deserialize)]
struct Manifest {
    fingerprint: String,
}

/// Encodings of (image, query) pairs on disk, for one backbone state.
#[derive(Debug)]
pub struct FeatureCache {
    dir: PathBuf,
    device: Device,
    hits: Cell<usize>,
    misses: Cell<usize>,
}

impl FeatureCache {
    /// Opens (or creates) the cache in `dir` for `fingerprint`; entries
    /// made under another fingerprint are removed.
    pub fn open(dir: &Path, fingerprint: &str, device: &Device) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| TrainingError::io(dir, e))?;
        let manifest = dir.join(MANIFEST);
        let current = match std::fs::read_to_string(&manifest) {
            Ok(text) => Some(
                serde_json::from_str::<Manifest>(&text)
                    .map_err(|e| pvla_backbone::BackboneError::Format {
                        path: manifest.clone(),
                        message: format!("not a feature cache manifest: {e}"),
                    })?
                    .fingerprint,
            ),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(TrainingError::io(&manifest, e)),
        };
        if current.as_deref() != Some(fingerprint) {
            // Stale (or foreign) entries go before the new manifest is written.
            let entries = std::fs::read_dir(dir).map_err(|e| TrainingError::io(dir, e))?;
            for entry in entries {
                let path = entry.map_err(|e| TrainingError::io(dir, e))?.path();
                if path.extension().is_some_and(|x| x == "safetensors") {
                    std::fs::remove_file(&path).map_err(|e| TrainingError::io(&path, e))?;
                }
            }
            let text = serde_json::to_string(&Manifest {
                fingerprint: fingerprint.to_string(),
            })
            .map_err(|e| pvla_backbone::BackboneError::Format {
                path: manifest.clone(),
                message: e.to_string(),
            })?;
            std::fs::write(&manifest, text).map_err(|e| TrainingError::io(&manifest, e))?;
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            device: device.clone(),
            hits: Cell::new(0),
            misses: Cell::new(0),
        })
    }

    /// How many encodings were read from disk and how many computed.
    pub fn counts(&self) -> (usize, usize) {
        (self.hits.get(), self.misses.get())
    }

    /// The file of (image, query).
    fn entry(&self, image: &RgbImage, query: &str) -> PathBuf {
        let mut h = Fnv64::default();
        h.update(&image.width().to_le_bytes());
        h.update(&image.height().to_le_bytes());
        h.update(image.as_raw());
        h.update(&[0xff]);
        h.update(query.as_bytes());
        self.dir.join(format!("{:016x}.safetensors", h.finish()))
    }

    /// `backbone`'s encoding of `image` and `query` with base weights, from
    /// the cache or computed and stored.
    pub fn encode(
        &self,
        backbone: &dyn Backbone,
        image: &RgbImage,
        query: &str,
    ) -> Result<BackboneOutput> {
        let path = self.entry(image, query);
        if path.is_file() {
            self.hits.set(self.hits.get() + 1);
            return self.read(&path);
        }
        self.misses.set(self.misses.get() + 1);
        let out = backbone.encode(image, query, None)?;
        let ranges = Tensor::from_vec(
            vec![
                out.visual_range.start as u32,
                out.visual_range.end as u32,
                out.text_range.start as u32,
                out.text_range.end as u32,
            ],
            4,
            &Device::Cpu,
        )?;
        let tensors: HashMap<String, Tensor> = HashMap::from([
            ("hidden".to_string(), out.hidden.to_device(&Device::Cpu)?),
            (
                "visual_features".to_string(),
                out.visual_features.to_device(&Device::Cpu)?,
            ),
            ("ranges".to_string(), ranges),
        ]);
        let partial = path.with_extension("partial");
        candle_core::safetensors::save(&tensors, &partial)?;
        std::fs::rename(&partial, &path).map_err(|e| TrainingError::io(&path, e))?;
        Ok(out)
    }

    fn read(&self, path: &Path) -> Result<BackboneOutput> {
        let bad = |message: String| -> TrainingError {
            pvla_backbone::BackboneError::Format {
                path: path.to_path_buf(),
                message,
            }
            .into()
        };
        let mut t = candle_core::safetensors::load(path, &self.device)
            .map_err(|e| bad(format!("not a cached encoding: {e}")))?;
        let mut take = |name: &str| {
            t.remove(name)
                .ok_or_else(|| bad(format!("cached encoding without `{name}`")))
        };
        let hidden = take("hidden")?;
        let visual_features = take("visual_features")?;
        let ranges = take("ranges")?;
        if ranges.dtype() != DType::U32 || ranges.dims() != [4] {
            return Err(bad(format!(
                "`ranges` is {:?} {:?}, expected u32 [4]",
                ranges.dtype(),
                ranges.dims()
            )));
        }
        let r: Vec<usize> = ranges
            .to_vec1::<u32>()?
            .into_iter()
            .map(|v| v as usize)
            .collect();
        let out = BackboneOutput {
            hidden,
            visual_features,
            visual_range: r[0]..r[1],
            text_range: r[2]..r[3],
        };
        out.validate()
            .map_err(|e| bad(format!("invalid cached encoding: {e}")))?;
        Ok(out)
    }
}
