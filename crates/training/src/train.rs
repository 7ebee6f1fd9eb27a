//! Staged training: the schedule of the paper, driven by a TOML file.
//!
//! ```toml
//! seed = 0
//! dataset = "data/train"          # relative to this file
//! eval_dataset = "data/val"       # optional
//! out = "runs/demo"
//! batch_size = 16
//! eval_every = 100                # steps; 0 = only at the end of a stage
//! checkpoint_every = 200          # steps; 0 = only at the end of a stage
//! resume = true                   # continue from out/checkpoint if it exists
//!
//! [optimizer]                     # AdamW, linear warm-up then cosine decay
//! lr = 1e-3
//! grad_clip = 1.0
//!
//! [[stage]]
//! name = "backbone-pretrain"
//! kind = "text"                   # trains the backbone on Embodied-R1 answers
//! steps = 400
//! train = ["backbone"]
//!
//! [[stage]]
//! name = "geometry-warmup"        # adapter, queries and heads
//! experts = ["pointing", "ofg", "vtg", "attention"]
//! train = ["adapter", "queries", "head"]
//! steps = 300
//!
//! [[stage]]
//! name = "lora-specialization"    # LoRA only
//! experts = ["pointing", "ofg", "vtg"]
//! train = ["lora"]
//! steps = 200
//!
//! [[stage]]
//! name = "ofg-source"             # task continuation on a named subset
//! experts = ["ofg"]
//! train = ["lora.ofg", "adapter", "queries.ofg", "head.ofg"]
//! steps = 100
//! datasets = ["data/train", "data/more"]  # optional: this stage's batches, pooled
//!
//! [[stage]]
//! name = "pointing-grpo"
//! kind = "grpo"
//! experts = ["pointing"]
//! train = ["head.pointing"]
//! steps = 100
//! grpo = { samples = 8, rho = 0.2 }
//! ```
//!
//! With a `[backbone]` section the heads train on a frozen Hugging Face
//! backbone instead of the embedded one ([`crate::learner::FrozenHeads`]):
//!
//! ```toml
//! [backbone]
//! kind = "qwen2_5_vl"
//! checkpoint = "checkpoints/Embodied-R1-3B"   # or a NORA-1.5 directory
//! cache = "runs/demo/features"                # optional; default <out>/features
//! ```
//!
//! Only `adapter`, `queries.{e}` and `head.{e}` exist then; text stages and
//! the `backbone`/`lora` groups are refused by name.
//!
//! `train` names parameter groups (see [`pvla_grounding::model`]); `queries`, `head`
//! and `lora` expand to that group of every expert of the stage. Only the
//! named groups reach the optimizer: everything else is frozen. Batches and
//! GRPO noise are drawn from streams keyed by (seed, stage, step), so a run
//! is reproducible and a resumed run sees the same batches; the AdamW moments
//! are checkpointed too ([`crate::optim`]), so a run stopped mid-stage and
//! resumed takes exactly the steps of the uninterrupted run.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor, Var};
use candle_nn::{Optimizer, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::dataset::{Dataset, Sample};
use crate::error::{Result, TrainingError};
use crate::eval::{EvalReport, HeadKind, evaluate};
use crate::grpo::{GrpoConfig, GrpoStats, grpo_loss};
use crate::learner::{FrozenBackboneConfig, FrozenHeads, Learner};
use crate::objective::{expert_loss_with, text_loss};
use crate::optim::{AdamWParams, CheckpointedAdamW};
use pvla_backbone::Expert;
use pvla_backbone::embedded::EmbeddedConfig;
use pvla_backbone::tokenizer::Tokenizer;
use pvla_grounding::heads::PointingHead;
use pvla_grounding::losses::LossWeights;
use pvla_grounding::model::{GroundingModel, ModelConfig};

/// AdamW and its schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizerConfig {
    /// Peak learning rate.
    pub lr: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
    /// Linear warm-up steps at the start of each stage.
    pub warmup_steps: usize,
    /// Final learning rate of the cosine decay, as a fraction of `lr`.
    pub min_lr_ratio: f64,
    /// Global gradient-norm clip (0 = off).
    pub grad_clip: f64,
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            weight_decay: 0.01,
            warmup_steps: 10,
            min_lr_ratio: 0.1,
            grad_clip: 1.0,
        }
    }
}

impl OptimizerConfig {
    /// Learning rate at `step` of a stage of `total` steps with peak `lr`.
    pub fn lr_at(&self, lr: f64, step: usize, total: usize) -> f64 {
        if step < self.warmup_steps {
            return lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = total.saturating_sub(self.warmup_steps).max(1) as f64;
        let t = ((step - self.warmup_steps) as f64 / span).min(1.0);
        let min = lr * self.min_lr_ratio;
        min + 0.5 * (lr - min) * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

/// What a stage optimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StageKind {
    /// The experts' weighted spatial objective.
    #[default]
    Supervised,
    /// The LM objective on Embodied-R1 formatted answers (backbone and text baseline).
    Text,
    /// GRPO refinement of the Pointing head.
    Grpo,
}

/// One stage of the schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageConfig {
    /// Name for logs and the progress bar.
    pub name: String,
    /// What it optimises.
    #[serde(default)]
    pub kind: StageKind,
    /// Optimizer steps.
    pub steps: usize,
    /// Experts trained (unused for `text`).
    #[serde(default)]
    pub experts: Vec<Expert>,
    /// Parameter groups the optimizer may change.
    pub train: Vec<String>,
    /// Peak learning rate override.
    #[serde(default)]
    pub lr: Option<f64>,
    /// Data sets this stage draws its batches from, pooled (relative to the
    /// file; default: the run's `dataset`). A late stage can so add scenes
    /// the earlier ones did not see without changing what they trained on.
    #[serde(default)]
    pub datasets: Vec<PathBuf>,
    /// GRPO hyper-parameters (for `kind = "grpo"`).
    #[serde(default)]
    pub grpo: GrpoConfig,
}

/// Vocabulary options.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TokenizerConfig {
    /// Minimum count for a word to enter the vocabulary.
    pub min_count: usize,
    /// Largest vocabulary.
    pub max_size: usize,
}

impl Default for TokenizerConfig {
    fn default() -> Self {
        Self {
            min_count: 1,
            max_size: 4096,
        }
    }
}

/// `train.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of initialisation, batches and GRPO noise.
    #[serde(default)]
    pub seed: u64,
    /// Training data set directory.
    pub dataset: PathBuf,
    /// Evaluation data set directory (defaults to the training set).
    #[serde(default)]
    pub eval_dataset: Option<PathBuf>,
    /// Output directory (checkpoints, `log.jsonl`).
    pub out: PathBuf,
    /// Use only the first samples of the training set.
    #[serde(default)]
    pub limit: Option<usize>,
    /// Samples scored at each evaluation.
    #[serde(default = "default_eval_samples")]
    pub eval_samples: usize,
    /// Samples per step and expert.
    #[serde(default = "default_batch")]
    pub batch_size: usize,
    /// Evaluate every K steps (0: at the end of each stage only).
    #[serde(default)]
    pub eval_every: usize,
    /// Checkpoint every K steps (0: at the end of each stage only).
    #[serde(default)]
    pub checkpoint_every: usize,
    /// Continue from `out/checkpoint` when it exists.
    #[serde(default)]
    pub resume: bool,
    /// A frozen backbone the heads read (`[backbone] kind = "qwen2_5_vl"`):
    /// only the heads' groups train, from cached hidden states. Without it
    /// the embedded backbone of `[model.backbone]` trains end to end.
    #[serde(default)]
    pub backbone: Option<FrozenBackboneConfig>,
    /// Model sizes.
    #[serde(default)]
    pub model: ModelConfig,
    /// Vocabulary options.
    #[serde(default)]
    pub tokenizer: TokenizerConfig,
    /// Optimizer.
    #[serde(default)]
    pub optimizer: OptimizerConfig,
    /// Loss weights.
    #[serde(default)]
    pub loss: LossWeights,
    /// The stage schedule, in order.
    #[serde(rename = "stage")]
    pub stages: Vec<StageConfig>,
}

fn default_eval_samples() -> usize {
    64
}

fn default_batch() -> usize {
    16
}

impl TrainConfig {
    /// Reads and validates a TOML file; relative paths are resolved against its directory.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainingError::io(path, e))?;
        let mut cfg: TrainConfig =
            toml::from_str(&text).map_err(|e| pvla_backbone::BackboneError::Format {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        let base = path.parent().unwrap_or(Path::new("."));
        let abs = |p: &Path| {
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                base.join(p)
            }
        };
        cfg.dataset = abs(&cfg.dataset);
        cfg.out = abs(&cfg.out);
        cfg.eval_dataset = cfg.eval_dataset.as_deref().map(abs);
        for stage in &mut cfg.stages {
            for d in &mut stage.datasets {
                *d = abs(d);
            }
        }
        if let Some(b) = cfg.backbone.as_mut() {
            b.checkpoint = abs(&b.checkpoint);
            b.cache = b.cache.as_deref().map(abs);
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// Rejects empty schedules, zero batch sizes and stages that train nothing.
    pub fn validate(&self) -> Result<()> {
        if self.batch_size == 0 {
            return Err(TrainingError::config("batch_size", 0, "must be at least 1"));
        }
        if self.stages.is_empty() {
            return Err(TrainingError::config(
                "stage",
                "[]",
                "at least one [[stage]] is required",
            ));
        }
        if self.backbone.is_some() && self.model.backbone != EmbeddedConfig::default() {
            return Err(TrainingError::config(
                "model.backbone",
                "set",
                "sizes the embedded backbone, which a run with [backbone] does not build",
            ));
        }
        for (i, s) in self.stages.iter().enumerate() {
            let field = |f: &str| format!("stage[{i}] ({}).{f}", s.name);
            if self.backbone.is_some() && s.kind == StageKind::Text {
                return Err(TrainingError::config(
                    &field("kind"),
                    "text",
                    "trains the embedded backbone's LM; on a frozen [backbone] the text baseline is the released model itself",
                ));
            }
            if s.train.is_empty() {
                return Err(TrainingError::config(
                    &field("train"),
                    "[]",
                    "names no parameter group",
                ));
            }
            if s.kind != StageKind::Text && s.experts.is_empty() {
                return Err(TrainingError::config(
                    &field("experts"),
                    "[]",
                    "a non-text stage needs experts",
                ));
            }
            if let Some(e) = s.experts.iter().find(|e| !self.model.experts.contains(e)) {
                return Err(TrainingError::config(
                    &field("experts"),
                    e,
                    "the model does not carry this expert",
                ));
            }
            if s.kind == StageKind::Grpo {
                if s.experts != [Expert::Pointing] {
                    return Err(TrainingError::config(
                        &field("experts"),
                        format!("{:?}", s.experts),
                        "GRPO refines the pointing expert only",
                    ));
                }
                if s.train.iter().any(|g| g != "head" && g != "head.pointing") {
                    return Err(TrainingError::config(
                        &field("train"),
                        format!("{:?}", s.train),
                        "GRPO acts on the pointing head only (its frozen copy is the KL reference)",
                    ));
                }
                if s.grpo.samples < 2 || s.grpo.rho.is_nan() || s.grpo.rho <= 0.0 {
                    return Err(TrainingError::config(
                        &field("grpo"),
                        format!("{:?}", s.grpo),
                        "needs samples >= 2 and rho > 0",
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Expands a stage's `train` list into existing group names.
pub fn resolve_groups(model: &dyn Learner, stage: &StageConfig) -> Result<Vec<String>> {
    let groups = model.groups();
    let mut out = BTreeSet::new();
    for g in &stage.train {
        if matches!(g.as_str(), "queries" | "head" | "lora") {
            for e in &stage.experts {
                let name = format!("{g}.{e}");
                if groups.get(&name).is_some_and(|m| !m.all_vars().is_empty()) {
                    out.insert(name);
                }
            }
        } else if groups.contains_key(g) {
            out.insert(g.clone());
        } else {
            return Err(pvla_backbone::BackboneError::Unknown {
                what: "parameter group",
                name: g.clone(),
                known: groups.keys().cloned().collect::<Vec<_>>().join(", "),
            }
            .into());
        }
    }
    Ok(out.into_iter().collect())
}

/// The variables of the groups named `groups` among `all` (a model's
/// [`GroundingModel::groups`] or [`pvla_grounding::typed::TypedHeads::groups`]),
/// in a stable order.
pub fn trainable_vars(all: &BTreeMap<String, VarMap>, groups: &[String]) -> Vec<Var> {
    let mut vars = Vec::new();
    for g in groups {
        if let Some(m) = all.get(g) {
            let data = m.data().lock().expect("var map lock poisoned");
            let mut named: Vec<_> = data.iter().collect();
            named.sort_by(|a, b| a.0.cmp(b.0));
            vars.extend(named.into_iter().map(|(_, v)| v.clone()));
        }
    }
    vars
}

/// Backward, clip the global gradient norm of `vars` to `clip`, and step. Returns the pre-clip norm.
pub fn optimizer_step(
    opt: &mut impl Optimizer,
    vars: &[Var],
    loss: &Tensor,
    clip: f64,
) -> Result<f64> {
    let mut grads = loss.backward()?;
    let mut sq = 0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            sq += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
        }
    }
    let norm = sq.sqrt();
    if !norm.is_finite() {
        return Err(pvla_backbone::BackboneError::NonFinite {
            what: "gradient norm".into(),
            value: norm as f32,
            index: 0,
        }
        .into());
    }
    if clip > 0.0 && norm > clip {
        let scale = clip / norm;
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), (g * scale)?);
            }
        }
    }
    opt.step(&grads)?;
    Ok(norm)
}

fn stream(seed: u64, stage: usize, step: usize, salt: u64) -> ChaCha8Rng {
    let k = seed
        ^ (stage as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (step as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ salt.wrapping_mul(0x1656_67B1_9E37_79F9);
    ChaCha8Rng::seed_from_u64(k)
}

/// A batch of `n` sample indices drawn with replacement.
fn draw(rng: &mut ChaCha8Rng, len: usize, n: usize) -> Vec<usize> {
    (0..n).map(|_| rng.random_range(0..len)).collect()
}

/// A frozen copy of the Pointing head: the KL reference of GRPO.
pub fn snapshot_pointing(model: &dyn Learner) -> Result<PointingHead> {
    reference_head(model, pointing_tensors(model)?)
}

/// Detached copies of the Pointing head's tensors, by checkpoint name.
fn pointing_tensors(model: &dyn Learner) -> Result<HashMap<String, Tensor>> {
    let map = model.groups().get("head.pointing").ok_or_else(|| {
        pvla_backbone::BackboneError::Unsupported("the model has no pointing head".into())
    })?;
    map.data()
        .lock()
        .expect("var map lock poisoned")
        .iter()
        .map(|(k, v)| Ok((k.clone(), v.as_tensor().copy()?.detach())))
        .collect()
}

/// A Pointing head built from `tensors` (a snapshot or a saved reference).
fn reference_head(model: &dyn Learner, tensors: HashMap<String, Tensor>) -> Result<PointingHead> {
    let vb = VarBuilder::from_tensors(tensors, candle_core::DType::F32, model.device());
    Ok(PointingHead::new(
        model.heads_config(),
        model.adapter_config().dim,
        model.heads().widths().visual_channels,
        vb,
    )?)
}

/// One GRPO step's loss on `batch` against the reference head.
pub fn grpo_step_loss(
    model: &dyn Learner,
    reference: &PointingHead,
    batch: &[&Sample],
    cfg: &GrpoConfig,
    seed: u64,
) -> Result<(Tensor, GrpoStats)> {
    let enc = model.encode(batch, Expert::Pointing, false)?;
    let a = model.heads().adapt(&enc, Expert::Pointing)?;
    let head = model.heads().pointing_head()?;
    // Validation keeps GRPO stages to the Pointing head, so the adapter output is a constant here.
    let grounded = a.grounded.detach();
    let visual = enc.visual_features.detach();
    let pixels = enc.pixels.as_ref();
    let mu = head.forward(&grounded, &visual, pixels)?.points;
    let mu_ref = reference
        .forward(&grounded, &visual, pixels)?
        .points
        .detach();
    let boxes: Vec<[f32; 4]> = batch.iter().map(|s| s.record.goal_bbox).collect();
    let targets: Vec<[f32; 2]> = batch.iter().map(|s| s.record.place_point).collect();
    grpo_loss(
        &mu,
        head.log_sigma(),
        &mu_ref,
        &reference.log_sigma().detach(),
        &boxes,
        &targets,
        cfg,
        seed,
    )
}

/// Where a run stands (`out/checkpoint/train_state.json`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrainState {
    /// Index of the stage in progress.
    pub stage: usize,
    /// Steps of that stage already taken.
    pub step: usize,
}

/// A summary of a finished run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainSummary {
    /// Final loss of each stage.
    pub final_loss: Vec<(String, f64)>,
    /// Samples processed per second over the run (backbone passes, all experts).
    pub samples_per_second: f64,
    /// The last evaluation.
    pub last_eval: Option<EvalReport>,
}

/// What the trainer reports as it goes (the CLI draws its progress bar from it).
#[derive(Debug, Clone, Copy)]
pub enum Progress<'a> {
    /// A stage begins (or resumes at step `first`) and will run to `steps`.
    StageStarted {
        stage: &'a str,
        steps: usize,
        first: usize,
    },
    /// Optimizer step `step` of `steps` is done.
    Step {
        stage: &'a str,
        step: usize,
        steps: usize,
        loss: f64,
        /// The GRPO stage's reward statistics of this step.
        grpo: Option<&'a GrpoStats>,
        /// The evaluation taken after this step, if one was.
        eval: Option<&'a EvalReport>,
    },
    /// A stage ran to its end; `loss` is its last step's.
    StageFinished { stage: &'a str, loss: f64 },
    /// The step budget ran out before step `step` of the stage (checkpoint written).
    Stopped { stage: &'a str, step: usize },
}

/// The optimizer and references of the stage in progress.
struct StageState {
    groups: Vec<String>,
    vars: Vec<Var>,
    lr: f64,
    opt: CheckpointedAdamW,
    reference_tensors: Option<HashMap<String, Tensor>>,
    reference: Option<PointingHead>,
}

/// What a run accumulates across stages.
struct RunProgress {
    budget: Option<usize>,
    processed: usize,
    clock: std::time::Instant,
    summary: TrainSummary,
}

/// Runs a [`TrainConfig`].
pub struct Trainer {
    cfg: TrainConfig,
    model: Box<dyn Learner>,
    /// Every training data set, each loaded once: the run's `dataset` first,
    /// then those the stages name.
    data: Vec<Dataset>,
    /// Per stage, the indices into `data` it draws from.
    pools: Vec<Vec<usize>>,
    eval: Option<Dataset>,
}

/// The training data sets of `cfg` (the run's first) and each stage's pool
/// of them; a directory named by several stages is read once.
fn load_training_data(cfg: &TrainConfig) -> Result<(Vec<Dataset>, Vec<Vec<usize>>)> {
    let waypoints = cfg.model.heads.waypoints;
    let mut data = vec![Dataset::load(&cfg.dataset, cfg.limit, waypoints)?];
    // Compared as canonical paths, so `data/a` and `./data/a` are one set.
    let key = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    let mut keys = vec![key(&cfg.dataset)];
    let mut pools = Vec::with_capacity(cfg.stages.len());
    for (s, stage) in cfg.stages.iter().enumerate() {
        if stage.datasets.is_empty() {
            pools.push(vec![0]);
            continue;
        }
        let mut pool = Vec::with_capacity(stage.datasets.len());
        for dir in &stage.datasets {
            let k = key(dir);
            let index = match keys.iter().position(|known| *known == k) {
                Some(i) => i,
                None => {
                    data.push(Dataset::load(dir, cfg.limit, waypoints)?);
                    keys.push(k);
                    data.len() - 1
                }
            };
            if pool.contains(&index) {
                // Listed twice it would be drawn twice as often, unsaid.
                return Err(TrainingError::config(
                    &format!("stage[{s}] ({}).datasets", stage.name),
                    dir.display(),
                    "names a data set the stage already lists",
                ));
            }
            pool.push(index);
        }
        pools.push(pool);
    }
    Ok((data, pools))
}

impl Trainer {
    /// Loads the data, builds the tokenizer from the training text and the model (or resumes).
    pub fn new(cfg: TrainConfig, device: &Device) -> Result<Self> {
        let waypoints = cfg.model.heads.waypoints;
        let (data, pools) = load_training_data(&cfg)?;
        let eval = match &cfg.eval_dataset {
            Some(p) => Some(Dataset::load(p, Some(cfg.eval_samples), waypoints)?),
            None => None,
        };
        let ckpt = cfg.out.join("checkpoint");
        let resuming = cfg.resume && ckpt.join("train_state.json").exists();
        let model: Box<dyn Learner> = if let Some(b) = &cfg.backbone {
            let cache = b.cache.clone().unwrap_or_else(|| cfg.out.join("features"));
            if resuming {
                Box::new(FrozenHeads::load(&ckpt, &cache, device)?)
            } else {
                Box::new(FrozenHeads::new(
                    b,
                    cfg.model.adapter,
                    &cfg.model.heads,
                    &cfg.model.experts,
                    cfg.seed,
                    &cache,
                    device,
                )?)
            }
        } else if resuming {
            Box::new(GroundingModel::load(&ckpt, device)?)
        } else {
            let mut corpus = Vec::new();
            for ds in &data {
                corpus.extend(ds.corpus()?);
            }
            let tok = Tokenizer::build(
                corpus.iter().map(String::as_str),
                cfg.tokenizer.min_count,
                cfg.tokenizer.max_size,
            );
            Box::new(GroundingModel::new(
                cfg.model.clone(),
                tok,
                cfg.seed,
                device,
            )?)
        };
        Ok(Self {
            cfg,
            model,
            data,
            pools,
            eval,
        })
    }

    /// The model being trained.
    pub fn model(&self) -> &dyn Learner {
        self.model.as_ref()
    }

    /// The data sets stage `index` draws from, with their sample counts
    /// (none for a stage the schedule does not have).
    pub fn stage_data(&self, index: usize) -> Vec<(&Path, usize)> {
        self.pools.get(index).map_or_else(Vec::new, |pool| {
            pool.iter()
                .map(|&i| (self.data[i].dir.as_path(), self.data[i].samples.len()))
                .collect()
        })
    }

    fn resume_state(&self) -> Result<TrainState> {
        let p = self.cfg.out.join("checkpoint").join("train_state.json");
        if !(self.cfg.resume && p.exists()) {
            return Ok(TrainState { stage: 0, step: 0 });
        }
        let text = std::fs::read_to_string(&p).map_err(|e| TrainingError::io(&p, e))?;
        serde_json::from_str(&text).map_err(|e| {
            pvla_backbone::BackboneError::Format {
                path: p.clone(),
                message: e.to_string(),
            }
            .into()
        })
    }

    fn optimizer_state_path(&self) -> PathBuf {
        self.cfg
            .out
            .join("checkpoint")
            .join("optimizer.safetensors")
    }

    fn reference_path(&self) -> PathBuf {
        self.cfg
            .out
            .join("checkpoint")
            .join("grpo_reference.safetensors")
    }

    /// Saves the model, the state of a stage in progress (optimizer moments,
    /// and GRPO's reference head; none at a stage boundary, where the next
    /// stage starts afresh), then the state file last, so a crash mid-write
    /// leaves the previous state valid.
    fn checkpoint(
        &self,
        state: TrainState,
        in_progress: Option<(&CheckpointedAdamW, Option<&HashMap<String, Tensor>>)>,
    ) -> Result<()> {
        let dir = self.cfg.out.join("checkpoint");
        self.model.save(&dir)?;
        if let Some((opt, reference)) = in_progress {
            opt.save(&self.optimizer_state_path())?;
            if let Some(tensors) = reference {
                candle_core::safetensors::save(tensors, self.reference_path())?;
            }
        }
        let p = dir.join("train_state.json");
        let text =
            serde_json::to_string(&state).map_err(|e| pvla_backbone::BackboneError::Format {
                path: p.clone(),
                message: e.to_string(),
            })?;
        std::fs::write(&p, text).map_err(|e| TrainingError::io(&p, e))
    }

    fn log(&self, value: serde_json::Value) -> Result<()> {
        use std::io::Write;
        let p = self.cfg.out.join("log.jsonl");
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&p)
            .map_err(|e| TrainingError::io(&p, e))?;
        writeln!(f, "{value}").map_err(|e| TrainingError::io(&p, e))
    }

    /// Scores the heads a stage trains on the evaluation set.
    pub fn evaluate_stage(&self, stage: &StageConfig) -> Result<EvalReport> {
        let ds = self.eval.as_ref().unwrap_or(&self.data[0]);
        let samples: Vec<&Sample> = ds.samples.iter().take(self.cfg.eval_samples).collect();
        let kinds: Vec<HeadKind> = match stage.kind {
            StageKind::Text => vec![HeadKind::Text],
            _ => stage.experts.iter().map(|e| HeadKind::Typed(*e)).collect(),
        };
        evaluate(
            self.model.as_ref(),
            &samples,
            &kinds,
            self.cfg.batch_size,
            32,
        )
    }

    /// Runs every stage from where the checkpoint left off, reporting each
    /// step to `progress`.
    pub fn run(&mut self, progress: &mut dyn FnMut(Progress<'_>)) -> Result<TrainSummary> {
        self.run_limited(progress, None)
    }

    /// Like [`Self::run`], but stops after `max_steps` optimizer steps (if
    /// given), with a checkpoint, so a long schedule can be trained in parts.
    pub fn run_limited(
        &mut self,
        progress: &mut dyn FnMut(Progress<'_>),
        max_steps: Option<usize>,
    ) -> Result<TrainSummary> {
        std::fs::create_dir_all(&self.cfg.out).map_err(|e| TrainingError::io(&self.cfg.out, e))?;
        let start = self.resume_state()?;
        let mut run = RunProgress {
            budget: max_steps,
            processed: 0,
            clock: std::time::Instant::now(),
            summary: TrainSummary {
                final_loss: Vec::new(),
                samples_per_second: 0.0,
                last_eval: None,
            },
        };
        let stages = self.cfg.stages.clone();
        for (index, stage) in stages.iter().enumerate().skip(start.stage) {
            let first = if index == start.stage { start.step } else { 0 };
            let finished = self.run_stage(index, stage, first, &mut run, progress)?;
            if !finished {
                break;
            }
        }
        run.summary.samples_per_second =
            run.processed as f64 / run.clock.elapsed().as_secs_f64().max(1e-9);
        Ok(run.summary)
    }

    /// Runs stage `index` from step `first`; whether it ran to its end (false:
    /// the step budget ran out, with a checkpoint written).
    fn run_stage(
        &mut self,
        index: usize,
        stage: &StageConfig,
        first: usize,
        run: &mut RunProgress,
        progress: &mut dyn FnMut(Progress<'_>),
    ) -> Result<bool> {
        let mut state = self.begin_stage(stage, first)?;
        progress(Progress::StageStarted {
            stage: &stage.name,
            steps: stage.steps,
            first,
        });
        let mut last_loss = f64::NAN;
        for step in first..stage.steps {
            if run.budget == Some(0) {
                // Stopped mid-stage; the last step wrote a checkpoint.
                progress(Progress::Stopped {
                    stage: &stage.name,
                    step,
                });
                return Ok(false);
            }
            let lr = self.cfg.optimizer.lr_at(state.lr, step, stage.steps);
            state.opt.set_learning_rate(lr);
            let mut rng = stream(self.cfg.seed, index, step, 0);
            let (loss, grpo) =
                self.step_loss(index, stage, &state, &mut rng, &mut run.processed)?;
            last_loss = f64::from(loss.to_scalar::<f32>()?);
            if !last_loss.is_finite() {
                return Err(pvla_backbone::BackboneError::NonFinite {
                    what: format!("loss of stage `{}` at step {step}", stage.name),
                    value: last_loss as f32,
                    index: 0,
                }
                .into());
            }
            let grad_norm = optimizer_step(
                &mut state.opt,
                &state.vars,
                &loss,
                self.cfg.optimizer.grad_clip,
            )?;
            let done = step + 1;
            let end = done == stage.steps;
            let eval = if (self.cfg.eval_every > 0 && done % self.cfg.eval_every == 0) || end {
                let report = self.evaluate_stage(stage)?;
                self.log(serde_json::json!({"stage": stage.name, "step": done, "eval": report}))?;
                run.summary.last_eval = Some(report);
                run.summary.last_eval.as_ref()
            } else {
                None
            };
            self.log(serde_json::json!({
                "stage": stage.name,
                "step": done,
                "loss": last_loss,
                "grad_norm": grad_norm,
                "elapsed_s": run.clock.elapsed().as_secs_f64(),
            }))?;
            progress(Progress::Step {
                stage: &stage.name,
                step: done,
                steps: stage.steps,
                loss: last_loss,
                grpo: grpo.as_ref(),
                eval,
            });
            if let Some(b) = run.budget.as_mut() {
                *b = b.saturating_sub(1);
            }
            let out_of_budget = run.budget == Some(0);
            if (self.cfg.checkpoint_every > 0 && done % self.cfg.checkpoint_every == 0)
                || end
                || out_of_budget
            {
                let next = if end {
                    TrainState {
                        stage: index + 1,
                        step: 0,
                    }
                } else {
                    TrainState {
                        stage: index,
                        step: done,
                    }
                };
                let in_progress = (!end).then_some((&state.opt, state.reference_tensors.as_ref()));
                self.checkpoint(next, in_progress)?;
            }
        }
        progress(Progress::StageFinished {
            stage: &stage.name,
            loss: last_loss,
        });
        run.summary.final_loss.push((stage.name.clone(), last_loss));
        Ok(run.budget != Some(0))
    }

    /// The optimizer over the stage's groups (its moments read back when the
    /// stage resumes mid-way) and, for GRPO, the KL reference head.
    fn begin_stage(&self, stage: &StageConfig, first: usize) -> Result<StageState> {
        let groups = resolve_groups(self.model.as_ref(), stage)?;
        let vars = trainable_vars(self.model.groups(), &groups);
        let lr = stage.lr.unwrap_or(self.cfg.optimizer.lr);
        let mut opt = CheckpointedAdamW::new(
            vars.clone(),
            AdamWParams {
                lr,
                weight_decay: self.cfg.optimizer.weight_decay,
                ..AdamWParams::default()
            },
        )?;
        if first > 0 {
            opt.load(&self.optimizer_state_path(), first)?;
        }
        // GRPO's KL reference is the Pointing head as the stage began; a
        // stage resumed mid-way reads it back instead of re-snapshotting.
        let reference_tensors = if stage.kind != StageKind::Grpo {
            None
        } else if first > 0 {
            let p = self.reference_path();
            Some(
                candle_core::safetensors::load(&p, self.model.device()).map_err(|e| {
                    pvla_backbone::BackboneError::Format {
                        path: p.clone(),
                        message: format!("cannot read the GRPO reference head: {e}"),
                    }
                })?,
            )
        } else {
            Some(pointing_tensors(self.model.as_ref())?)
        };
        let reference = reference_tensors
            .clone()
            .map(|t| reference_head(self.model.as_ref(), t))
            .transpose()?;
        Ok(StageState {
            groups,
            vars,
            lr,
            opt,
            reference_tensors,
            reference,
        })
    }

    /// A batch of `self.cfg.batch_size` training samples of stage `index`'s
    /// pool drawn from `rng`, uniformly over the pool's samples.
    fn draw_batch(
        &self,
        index: usize,
        rng: &mut ChaCha8Rng,
        processed: &mut usize,
    ) -> Vec<&Sample> {
        let pool = &self.pools[index];
        let total = pool.iter().map(|&i| self.data[i].samples.len()).sum();
        let idx = draw(rng, total, self.cfg.batch_size);
        *processed += idx.len();
        // Index k of the pool is sample k of its sets laid end to end.
        idx.into_iter()
            .map(|mut k| {
                for &i in pool {
                    let samples = &self.data[i].samples;
                    if k < samples.len() {
                        return &samples[k];
                    }
                    k -= samples.len();
                }
                unreachable!("draw gives indices below the pool's total")
            })
            .collect()
    }

    /// One step's loss of stage `index`'s kind (and GRPO's reward statistics).
    fn step_loss(
        &self,
        index: usize,
        stage: &StageConfig,
        state: &StageState,
        rng: &mut ChaCha8Rng,
        processed: &mut usize,
    ) -> Result<(Tensor, Option<GrpoStats>)> {
        match stage.kind {
            StageKind::Text => {
                let batch = self.draw_batch(index, rng, processed);
                let embedded = self.model.embedded().ok_or_else(|| {
                    pvla_backbone::BackboneError::Unsupported(
                        "a text stage needs the embedded backbone".into(),
                    )
                })?;
                Ok((text_loss(embedded, &batch)?, None))
            }
            StageKind::Supervised => {
                // One batch per expert, each drawn in turn from the step's stream.
                let mut total: Option<Tensor> = None;
                for &e in &stage.experts {
                    let batch = self.draw_batch(index, rng, processed);
                    let through = state
                        .groups
                        .iter()
                        .any(|g| g == "backbone" || *g == format!("lora.{e}"));
                    let l =
                        expert_loss_with(self.model.as_ref(), &batch, e, &self.cfg.loss, through)?;
                    total = Some(match total {
                        Some(t) => (t + l)?,
                        None => l,
                    });
                }
                let total = total.ok_or_else(|| {
                    TrainingError::config(
                        &format!("stage.{}.experts", stage.name),
                        "[]",
                        "a supervised stage trains at least one expert",
                    )
                })?;
                Ok((total, None))
            }
            StageKind::Grpo => {
                let batch = self.draw_batch(index, rng, processed);
                let noise_seed = rng.random::<u64>();
                let reference = state.reference.as_ref().ok_or_else(|| {
                    pvla_backbone::BackboneError::Unsupported(
                        "a GRPO stage without its reference head".into(),
                    )
                })?;
                let (l, stats) = grpo_step_loss(
                    self.model.as_ref(),
                    reference,
                    &batch,
                    &stage.grpo,
                    noise_seed,
                )?;
                Ok((l, Some(stats)))
            }
        }
    }
}
