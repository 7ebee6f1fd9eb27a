//! Finding and memory-mapping a Qwen2.5-VL checkpoint directory.
//!
//! A checkpoint is `config.json`, `tokenizer.json` and the weights: either
//! `model.safetensors.index.json` naming the shard of every tensor, or one
//! `model.safetensors`. Shards are memory-mapped; each tensor is converted
//! to f32 (bf16/f16 checkpoints included) when the model asks for it. A
//! missing file, a missing tensor or a tensor of the wrong shape is an error
//! naming it and the file it should be in.
//!
//! A NORA-1.5 checkpoint (`declare-lab/nora-1.5`, a `VLAWithExpert` saved
//! by `PyTorchModelHubMixin`) is recognised by its `config.json`, which
//! holds the wrapper's arguments (`vlm_model_id`, ...) instead of a model
//! config. Its weights hold the VLM under `vlm.` beside the flow-matching
//! action expert (`action_expert.*`, `action_in_proj.*`, ...), which the
//! typed heads do not read and which is left unloaded. The VLM's own
//! config, tokenizer and image processor are not in that repository; they
//! go in the checkpoint's `vlm/` subdirectory (see [`nora15_hint`]).

use std::collections::{BTreeMap, HashMap};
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
/// The Hugging Face id of NORA-1.5 (EXECUTORS.md).
pub const NORA15_HF_ID: &str = "declare-lab/nora-1.5";
/// Where NORA-1.5's VLM config comes from: its `vlm_model_id`.
pub const NORA15_VLM_HF_ID: &str = "declare-lab/nora-long";
/// Where NORA-1.5's processor (tokenizer, image processor) comes from.
pub const NORA15_PROCESSOR_HF_ID: &str = "declare-lab/nora";
/// The subdirectory of a NORA-1.5 checkpoint that holds the VLM's files.
pub const NORA15_VLM_DIR: &str = "vlm";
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

/// How to get the Embodied-R1 weights, for messages about a missing file.
pub fn download_hint(dir: &Path) -> String {
    format!(
        "get the Embodied-R1 weights (Hugging Face `{EMBODIED_R1_HF_ID}`) with \
         `huggingface-cli download {EMBODIED_R1_HF_ID} --local-dir {}`",
        dir.display()
    )
}

/// How to complete a NORA-1.5 checkpoint directory.
pub fn nora15_hint(dir: &Path) -> String {
    let vlm = dir.join(NORA15_VLM_DIR);
    format!(
        "a NORA-1.5 checkpoint is `huggingface-cli download {NORA15_HF_ID} --local-dir {}` \
         plus its VLM's config in {vlm}: `huggingface-cli download {NORA15_VLM_HF_ID} {CONFIG_FILE} \
         --local-dir {vlm}` and `huggingface-cli download {NORA15_PROCESSOR_HF_ID} {TOKENIZER_FILE} \
         {PREPROCESSOR_FILE} --local-dir {vlm}`",
        dir.display(),
        vlm = vlm.display()
    )
}

/// What a checkpoint directory holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckpointKind {
    /// A Qwen2.5-VL model saved by transformers (Qwen's releases, Embodied-R1, NORA).
    Qwen25Vl,
    /// A NORA-1.5 `VLAWithExpert`: the VLM under `vlm.` plus an action expert.
    Nora15,
}

/// The files of one checkpoint directory.
#[derive(Debug, Clone)]
pub struct CheckpointFiles {
    /// The directory.
    pub dir: PathBuf,
    /// What it holds.
    pub kind: CheckpointKind,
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
        // Before config.json is read, the directory could be either kind.
        let either = || format!("{}; or {}", download_hint(dir), nora15_hint(dir));
        if !dir.is_dir() {
            return Err(BackboneError::MissingCheckpointFile {
                dir: dir.to_path_buf(),
                file: "the directory itself".into(),
                hint: either(),
            });
        }
        let root_config = dir.join(CONFIG_FILE);
        if !root_config.is_file() {
            return Err(BackboneError::MissingCheckpointFile {
                dir: dir.to_path_buf(),
                file: CONFIG_FILE.into(),
                hint: either(),
            });
        }
        let kind = checkpoint_kind(&root_config)?;
        // The model's own files: beside the weights, or in `vlm/` for NORA-1.5.
        let (model_dir, hint) = match kind {
            CheckpointKind::Qwen25Vl => (dir.to_path_buf(), download_hint(dir)),
            CheckpointKind::Nora15 => (dir.join(NORA15_VLM_DIR), nora15_hint(dir)),
        };
        let missing = |file: &str| BackboneError::MissingCheckpointFile {
            dir: dir.to_path_buf(),
            file: file.to_string(),
            hint: hint.clone(),
        };
        let relative = |file: &str| match kind {
            CheckpointKind::Qwen25Vl => file.to_string(),
            CheckpointKind::Nora15 => format!("{NORA15_VLM_DIR}/{file}"),
        };
        let config = model_dir.join(CONFIG_FILE);
        if !config.is_file() {
            return Err(missing(&relative(CONFIG_FILE)));
        }
        let tokenizer = model_dir.join(TOKENIZER_FILE);
        if !tokenizer.is_file() {
            return Err(missing(&relative(TOKENIZER_FILE)));
        }
        let preprocessor = Some(model_dir.join(PREPROCESSOR_FILE)).filter(|p| p.is_file());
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
            kind,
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

/// Reads the root `config.json` far enough to tell a model config from
/// NORA-1.5's wrapper arguments.
fn checkpoint_kind(path: &Path) -> Result<CheckpointKind> {
    let text = std::fs::read_to_string(path).map_err(|e| BackboneError::io(path, e))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| BackboneError::Format {
            path: path.to_path_buf(),
            message: format!("not JSON: {e}"),
        })?;
    let object = value.as_object().ok_or_else(|| BackboneError::Format {
        path: path.to_path_buf(),
        message: "not a JSON object".into(),
    })?;
    Ok(if object.contains_key("vlm_model_id") {
        CheckpointKind::Nora15
    } else {
        CheckpointKind::Qwen25Vl
    })
}

/// Where the two towers and the LM head live in the checkpoint's tensor names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TensorLayout {
    /// Prefix of the vision tower (`visual` or `model.visual`).
    pub vision: &'static str,
    /// Prefix of the language model (`model` or `model.language_model`).
    pub text: &'static str,
    /// Prefix of the LM head (read only when the embeddings are not tied).
    pub lm_head: &'static str,
}

impl TensorLayout {
    /// The original layout (Qwen2.5-VL releases, Embodied-R1, transformers 4.51).
    pub const ORIGINAL: TensorLayout = TensorLayout {
        vision: "visual",
        text: "model",
        lm_head: "lm_head",
    };
    /// The layout transformers 4.52+ and 5.x save.
    pub const NESTED: TensorLayout = TensorLayout {
        vision: "model.visual",
        text: "model.language_model",
        lm_head: "lm_head",
    };
    /// NORA-1.5: the VLM under `vlm.`, saved by transformers 4.54 (nested).
    pub const NORA15_NESTED: TensorLayout = TensorLayout {
        vision: "vlm.model.visual",
        text: "vlm.model.language_model",
        lm_head: "vlm.lm_head",
    };
    /// NORA-1.5 with the VLM's names in the original layout.
    pub const NORA15_ORIGINAL: TensorLayout = TensorLayout {
        vision: "vlm.visual",
        text: "vlm.model",
        lm_head: "vlm.lm_head",
    };

    /// Picks the layout from the embedding's name.
    pub fn detect(files: &CheckpointFiles) -> Result<Self> {
        let candidates: &[TensorLayout] = match files.kind {
            CheckpointKind::Qwen25Vl => &[Self::ORIGINAL, Self::NESTED],
            CheckpointKind::Nora15 => &[Self::NORA15_NESTED, Self::NORA15_ORIGINAL],
        };
        for &layout in candidates {
            if files
                .routing
                .contains_key(&format!("{}.embed_tokens.weight", layout.text))
            {
                return Ok(layout);
            }
        }
        let names: Vec<String> = candidates
            .iter()
            .map(|l| format!("{}.embed_tokens.weight", l.text))
            .collect();
        Err(BackboneError::MissingTensor {
            file: files.weights_manifest.clone(),
            tensor: names.join(" (or ") + ")",
        })
    }

    /// Whether `name` belongs to the VLM under this layout.
    fn holds(&self, name: &str) -> bool {
        [self.vision, self.text, self.lm_head].iter().any(|prefix| {
            name.strip_prefix(prefix)
                .is_some_and(|rest| rest.starts_with('.'))
        })
    }

    /// The checkpoint's tensors outside the VLM, counted by their first
    /// name component (NORA-1.5's `action_expert`, `action_in_proj`, ...):
    /// present in the files, never loaded.
    pub fn unused(&self, files: &CheckpointFiles) -> BTreeMap<String, usize> {
        let mut unused = BTreeMap::new();
        for name in files.routing.keys().filter(|n| !self.holds(n)) {
            let module = name.split('.').next().unwrap_or(name).to_string();
            *unused.entry(module).or_insert(0) += 1;
        }
        unused
    }
}
