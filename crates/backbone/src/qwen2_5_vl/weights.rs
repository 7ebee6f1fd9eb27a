//! Finding and memory-mapping a Qwen2.5-VL checkpoint directory.
//!
//! A checkpoint is `config.json`, `tokenizer.json` and the weights: either
//! `model.safetensors.index.json` naming the shard of every tensor, or one
//! `model.safetensors`. Shards are memory-mapped; each tensor is converted
//! to f32 (bf16/f16 checkpoints included) when the model asks for it. A
//! missing file, a missing tensor or a tensor of the wrong shape is an error
//! naming it and the file it should be in.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use candle_core::safetensors::MmapedSafetensors;
use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::VarBuilder;
use candle_nn::var_builder::SimpleBackend;
use serde::Deserialize;

use crate::error::{BackboneError, Result};

/// The Hugging Face id of the final Embodied-R1 model (REFERENCE.md).
pub const EMBODIED_R1_HF_ID: &str = "IffYuan/Embodied-R1-3B-v1";
/// The configuration file.
pub const CONFIG_FILE: &str = "config.json";
/// The tokenizer file.
pub const TOKENIZER_FILE: &str = "tokenizer.json";
/// The shard index of a sharded checkpoint.
pub const INDEX_FILE: &str = "model.safetensors.index.json";
/// The weights of an unsharded checkpoint.
pub const SINGLE_FILE: &str = "model.safetensors";
/// The image processor settings (optional; Qwen's defaults otherwise).
pub const PREPROCESSOR_FILE: &str = "preprocessor_config.json";

/// How to get the weights, for messages about a missing file.
pub fn download_hint(dir: &Path) -> String {
    format!(
        "get the Embodied-R1 weights (Hugging Face `{EMBODIED_R1_HF_ID}`) with \
         `huggingface-cli download {EMBODIED_R1_HF_ID} --local-dir {}`",
        dir.display()
    )
}

/// The files of one checkpoint directory.
#[derive(Debug, Clone)]
pub struct CheckpointFiles {
    /// The directory.
    pub dir: PathBuf,
    /// `config.json`.
    pub config: PathBuf,
    /// `tokenizer.json`.
    pub tokenizer: PathBuf,
    /// `preprocessor_config.json`, if present.
    pub preprocessor: Option<PathBuf>,
    /// The index for a sharded checkpoint, or the single weights file.
    pub weights_manifest: PathBuf,
    /// Tensor name -> the file holding it.
    pub routing: HashMap<String, PathBuf>,
}

#[derive(Debug, Deserialize)]
struct Index {
    weight_map: HashMap<String, String>,
}

impl CheckpointFiles {
    /// Locates every file and reads the tensor routing (headers only).
    pub fn locate(dir: &Path) -> Result<Self> {
        let missing = |file: &str| BackboneError::MissingCheckpointFile {
            dir: dir.to_path_buf(),
            file: file.to_string(),
            hint: download_hint(dir),
        };
        if !dir.is_dir() {
            return Err(BackboneError::MissingCheckpointFile {
                dir: dir.to_path_buf(),
                file: "the directory itself".into(),
                hint: download_hint(dir),
            });
        }
        let config = dir.join(CONFIG_FILE);
        if !config.is_file() {
            return Err(missing(CONFIG_FILE));
        }
        let tokenizer = dir.join(TOKENIZER_FILE);
        if !tokenizer.is_file() {
            return Err(missing(TOKENIZER_FILE));
        }
        let preprocessor = Some(dir.join(PREPROCESSOR_FILE)).filter(|p| p.is_file());
        let index_path = dir.join(INDEX_FILE);
        let single = dir.join(SINGLE_FILE);
        let mut routing = HashMap::new();
        let weights_manifest = if index_path.is_file() {
            let text = std::fs::read_to_string(&index_path)
                .map_err(|e| BackboneError::io(&index_path, e))?;
            let index: Index = serde_json::from_str(&text).map_err(|e| BackboneError::Format {
                path: index_path.clone(),
                message: format!("not a safetensors index: {e}"),
            })?;
            let mut shards: Vec<&String> = index.weight_map.values().collect();
            shards.sort();
            shards.dedup();
            for shard in shards {
                if !dir.join(shard).is_file() {
                    return Err(missing(&format!("{shard} (a shard named in {INDEX_FILE})")));
                }
            }
            for (name, shard) in index.weight_map {
                routing.insert(name, dir.join(shard));
            }
            index_path
        } else if single.is_file() {
            // SAFETY: checkpoint files are not modified while mapped.
            let st =
                unsafe { MmapedSafetensors::new(&single) }.map_err(|e| BackboneError::Format {
                    path: single.clone(),
                    message: format!("not a safetensors file: {e}"),
                })?;
            for (name, _) in st.tensors() {
                routing.insert(name, single.clone());
            }
            single
        } else {
            return Err(missing(&format!(
                "{INDEX_FILE} (sharded weights) or {SINGLE_FILE}"
            )));
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            config,
            tokenizer,
            preprocessor,
            weights_manifest,
            routing,
        })
    }

    /// A `VarBuilder` over the memory-mapped weights, converting to `dtype`, and the
    /// slot where the first loading error is kept with its file and tensor.
    pub fn var_builder(
        &self,
        dtype: DType,
        device: &Device,
    ) -> Result<(VarBuilder<'static>, LoadErrors)> {
        let mut files: Vec<&PathBuf> = self.routing.values().collect();
        files.sort();
        files.dedup();
        // SAFETY: checkpoint files are not modified while mapped.
        let tensors =
            unsafe { MmapedSafetensors::multi(&files) }.map_err(|e| BackboneError::Format {
                path: self.weights_manifest.clone(),
                message: format!("cannot map the weights: {e}"),
            })?;
        let errors = LoadErrors::default();
        let backend = CheckedSafetensors {
            tensors,
            routing: self.routing.clone(),
            manifest: self.weights_manifest.clone(),
            errors: errors.clone(),
        };
        let backend: Box<dyn SimpleBackend> = Box::new(backend);
        Ok((
            VarBuilder::from_backend(backend, dtype, device.clone()),
            errors,
        ))
    }
}

/// The first typed error met while the model pulled its tensors.
#[derive(Debug, Clone, Default)]
pub struct LoadErrors(Arc<Mutex<Option<BackboneError>>>);

impl LoadErrors {
    fn record(&self, e: BackboneError) -> candle_core::Error {
        let msg = e.to_string();
        if let Ok(mut slot) = self.0.lock()
            && slot.is_none()
        {
            *slot = Some(e);
        }
        candle_core::Error::Msg(msg)
    }

    /// Replaces a candle error by the typed error recorded for it, if any.
    pub fn explain(&self, e: BackboneError) -> BackboneError {
        match self.0.lock().ok().and_then(|mut s| s.take()) {
            Some(typed) => typed,
            None => e,
        }
    }
}

/// Memory-mapped safetensors that check names and shapes before loading.
struct CheckedSafetensors {
    tensors: MmapedSafetensors,
    routing: HashMap<String, PathBuf>,
    manifest: PathBuf,
    errors: LoadErrors,
}

impl CheckedSafetensors {
    fn load(
        &self,
        name: &str,
        shape: Option<&Shape>,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let file = self.routing.get(name).ok_or_else(|| {
            self.errors.record(BackboneError::MissingTensor {
                file: self.manifest.clone(),
                tensor: name.to_string(),
            })
        })?;
        let view = self.tensors.get(name).map_err(|_| {
            self.errors.record(BackboneError::MissingTensor {
                file: file.clone(),
                tensor: name.to_string(),
            })
        })?;
        if let Some(shape) = shape
            && view.shape() != shape.dims()
        {
            return Err(self.errors.record(BackboneError::TensorShape {
                file: file.clone(),
                tensor: name.to_string(),
                got: view.shape().to_vec(),
                expected: shape.dims().to_vec(),
            }));
        }
        // Converted on the CPU, then moved: a GPU never holds the bf16 copy.
        self.tensors
            .load(name, &Device::Cpu)?
            .to_dtype(dtype)?
            .to_device(dev)
    }
}

impl SimpleBackend for CheckedSafetensors {
    fn get(
        &self,
        s: Shape,
        name: &str,
        _h: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        self.load(name, Some(&s), dtype, dev)
    }

    fn get_unchecked(&self, name: &str, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        self.load(name, None, dtype, dev)
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.routing.contains_key(name)
    }
}

/// Where the two towers live in the checkpoint's tensor names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TensorLayout {
    /// Prefix of the vision tower (`visual` or `model.visual`).
    pub vision: &'static str,
    /// Prefix of the language model (`model` or `model.language_model`).
    pub text: &'static str,
}

impl TensorLayout {
    /// The original layout (Qwen2.5-VL releases, Embodied-R1, transformers 4.51).
    pub const ORIGINAL: TensorLayout = TensorLayout {
        vision: "visual",
        text: "model",
    };
    /// The layout transformers 4.52+ and 5.x save.
    pub const NESTED: TensorLayout = TensorLayout {
        vision: "model.visual",
        text: "model.language_model",
    };

    /// Picks the layout from the embedding's name.
    pub fn detect(files: &CheckpointFiles) -> Result<Self> {
        for layout in [Self::ORIGINAL, Self::NESTED] {
            if files
                .routing
                .contains_key(&format!("{}.embed_tokens.weight", layout.text))
            {
                return Ok(layout);
            }
        }
        Err(BackboneError::MissingTensor {
            file: files.weights_manifest.clone(),
            tensor: "model.embed_tokens.weight (or model.language_model.embed_tokens.weight)"
                .into(),
        })
    }
}
