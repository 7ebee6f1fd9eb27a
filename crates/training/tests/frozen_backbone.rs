//! Typed heads trained on a frozen Qwen2.5-VL (the tiny reference fixture of
//! `crates/backbone`) from hidden states cached on disk: the heads overfit a
//! batch, a cached run follows the uncached run's loss curve, and a changed
//! checkpoint empties the cache.
#![allow(clippy::unwrap_used)]

mod common;

use std::path::{Path, PathBuf};

use candle_core::Device;
use candle_nn::Optimizer;
use pvla_backbone::fingerprint::checkpoint_fingerprint;
use pvla_backbone::qwen2_5_vl::{Qwen25Vl, Qwen25VlOptions, open_qwen2_5_vl};
use pvla_backbone::{Backbone, BackboneOutput, Expert};
use pvla_grounding::adapter::AdapterConfig;
use pvla_grounding::heads::HeadsConfig;
use pvla_grounding::losses::LossWeights;
use pvla_grounding::metrics::point_in_box;
use pvla_grounding::typed::{BackboneWidths, TypedHeads};
use pvla_training::dataset::{Dataset, Sample, write_synthetic};
use pvla_training::eval::EvalConfig;
use pvla_training::features::FeatureCache;
use pvla_training::objective::{heads_loss, query, target_region};
use pvla_training::optim::{AdamWParams, CheckpointedAdamW};
use pvla_training::train::{TrainConfig, Trainer, optimizer_step, trainable_vars};

use common::logged_losses;

const EXPERTS: [Expert; 2] = [Expert::Pointing, Expert::Ofg];

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../backbone/tests/fixtures/qwen2_5_vl/model_single")
}

/// A copy of the files directly in `from` (a fixture checkpoint), to change.
pub fn copy_files(from: &Path) -> tempfile::TempDir {
    let copy = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, copy.path().join(p.file_name().unwrap())).unwrap();
    }
    copy
}

fn qwen() -> Qwen25Vl {
    open_qwen2_5_vl(&fixture(), Qwen25VlOptions::default()).unwrap()
}

/// Heads over the fixture's 64-wide hidden states and 64-channel F_vis
/// (OFG at 4x the 6 x 8 merged grid: 24 x 32 cells).
fn heads(seed: u64) -> TypedHeads {
    TypedHeads::new(
        AdapterConfig {
            dim: 32,
            queries: 4,
            heads: 1,
            ffn: 64,
            max_positions: 512,
        },
        &HeadsConfig {
            ofg_channels: 8,
            ofg_upsample: 4,
            ..HeadsConfig::default()
        },
        &EXPERTS,
        BackboneWidths {
            hidden_size: 64,
            visual_channels: 64,
        },
        seed,
        &Device::Cpu,
    )
    .unwrap()
}

fn samples(n: usize) -> (tempfile::TempDir, Dataset) {
    let dir = tempfile::tempdir().unwrap();
    // 224x168: smart resize keeps it (8 x 6 merged tokens of 28 px).
    write_synthetic(dir.path(), n, 224, 168, 5).unwrap();
    let ds = Dataset::load(dir.path(), None, 8).unwrap();
    (dir, ds)
}

/// Where the encodings come from: the backbone every time, or the cache.
enum Source<'a> {
    Live(&'a Qwen25Vl),
    Cached(&'a Qwen25Vl, &'a FeatureCache),
}

impl Source<'_> {
    fn encode(&self, s: &Sample, e: Expert) -> BackboneOutput {
        let q = query(s, Some(e)).unwrap();
        match self {
            Source::Live(m) => m.encode(&s.image, &q, None).unwrap(),
            Source::Cached(m, c) => c.encode(*m, &s.image, &q).unwrap(),
        }
    }
}

/// `steps` AdamW steps of both experts' losses (weighted by `w`) on the
/// whole batch; the loss per step.
fn train(
    heads: &TypedHeads,
    batch: &[&Sample],
    source: &Source,
    steps: usize,
    w: &LossWeights,
) -> Vec<f32> {
    let groups: Vec<String> = heads.groups().keys().cloned().collect();
    let vars = trainable_vars(heads.groups(), &groups);
    let mut opt = CheckpointedAdamW::new(
        vars.clone(),
        AdamWParams {
            lr: 5e-3,
            weight_decay: 0.0,
            ..AdamWParams::default()
        },
    )
    .unwrap();
    let mut curve = Vec::new();
    for _ in 0..steps {
        let mut total: Option<candle_core::Tensor> = None;
        for e in EXPERTS {
            let outs: Vec<BackboneOutput> = batch.iter().map(|s| source.encode(s, e)).collect();
            let enc = BackboneOutput::batch(&outs).unwrap();
            let l = heads_loss(heads, &enc, batch, e, w).unwrap();
            total = Some(match total {
                Some(t) => (t + l).unwrap(),
                None => l,
            });
        }
        let loss = total.unwrap();
        curve.push(loss.to_scalar::<f32>().unwrap());
        optimizer_step(&mut opt, &vars, &loss, 1.0).unwrap();
    }
    curve
}

/// The share of the batch whose readout of `e` lands in its target region.
fn pib(heads: &TypedHeads, batch: &[&Sample], source: &Source, e: Expert) -> f64 {
    let outs: Vec<BackboneOutput> = batch.iter().map(|s| source.encode(s, e)).collect();
    let enc = BackboneOutput::batch(&outs).unwrap();
    let (_, _, gh, gw) = enc.visual_features.dims4().unwrap();
    let out = heads.forward(&enc, e).unwrap();
    let preds = TypedHeads::decode(&out, (gh, gw), (224, 168)).unwrap();
    let inside = preds
        .iter()
        .zip(batch)
        .filter(|(p, s)| point_in_box(p.point(), target_region(s, Some(e)).0))
        .count();
    inside as f64 / batch.len() as f64
}

#[test]
fn heads_overfit_a_batch_from_cached_states_and_match_the_uncached_curve() {
    let model = qwen();
    let (_data, ds) = samples(4);
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    let cache_dir = tempfile::tempdir().unwrap();
    let fingerprint = checkpoint_fingerprint(&fixture(), "hidden_layer=last").unwrap();
    let cache = FeatureCache::open(cache_dir.path(), &fingerprint, &Device::Cpu).unwrap();

    // First cached run: every (sample, query) is computed once, then read.
    let steps = 12;
    let cached_heads = heads(11);
    let full = LossWeights::default();
    let cached = train(
        &cached_heads,
        &batch,
        &Source::Cached(&model, &cache),
        steps,
        &full,
    );
    let (hits, misses) = cache.counts();
    assert_eq!(
        misses,
        batch.len() * EXPERTS.len(),
        "one encode per sample and query"
    );
    assert_eq!(hits, (steps - 1) * batch.len() * EXPERTS.len());
    let live_heads = heads(11);
    let live = train(&live_heads, &batch, &Source::Live(&model), steps, &full);
    for (step, (a, b)) in cached.iter().zip(&live).enumerate() {
        assert!((a - b).abs() <= 1e-5, "step {step}: cached {a} vs live {b}");
    }
    assert!(cached[steps - 1] < cached[0], "{cached:?}");

    // Overfit from the cache alone (a reopened cache: no encode at all),
    // OFG on its Gaussian keypoint term, which can reach zero (the mask BCE
    // and the ranking hinge have positive floors on a coarse heatmap), as
    // the embedded backbone's overfit test does.
    let reopened = FeatureCache::open(cache_dir.path(), &fingerprint, &Device::Cpu).unwrap();
    let h = heads(12);
    let source = Source::Cached(&model, &reopened);
    let keypoint = LossWeights {
        ofg_mask: 0.0,
        rank: 0.0,
        suppress: 0.0,
        ..LossWeights::default()
    };
    let curve = train(&h, &batch, &source, 300, &keypoint);
    for e in EXPERTS {
        let p = pib(&h, &batch, &source, e);
        assert_eq!(
            p,
            1.0,
            "{e} PIB {p} after 300 steps; losses {:?}",
            &curve[290..]
        );
    }
    assert_eq!(reopened.counts().1, 0, "everything came from disk");
}

#[test]
fn a_changed_checkpoint_empties_the_cache() {
    let model = qwen();
    let (_data, ds) = samples(1);
    let s = &ds.samples[0];
    let q = query(s, Some(Expert::Pointing)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let a = checkpoint_fingerprint(&fixture(), "hidden_layer=last").unwrap();
    let b = checkpoint_fingerprint(&fixture(), "hidden_layer=1").unwrap();
    assert_ne!(a, b, "the settings are part of the fingerprint");

    let cache = FeatureCache::open(dir.path(), &a, &Device::Cpu).unwrap();
    let first = cache.encode(&model, &s.image, &q).unwrap();
    let again = FeatureCache::open(dir.path(), &a, &Device::Cpu).unwrap();
    let read = again.encode(&model, &s.image, &q).unwrap();
    assert_eq!(again.counts(), (1, 0));
    assert_eq!(read.visual_range, first.visual_range);
    assert_eq!(read.text_range, first.text_range);
    let d = (read.hidden - first.hidden)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert_eq!(d, 0.0);

    // Another fingerprint: the old entry is gone, the encode runs again.
    let other = FeatureCache::open(dir.path(), &b, &Device::Cpu).unwrap();
    other.encode(&model, &s.image, &q).unwrap();
    assert_eq!(other.counts(), (0, 1));

    // A file changed inside the checkpoint changes its fingerprint.
    let copy = copy_files(&fixture());
    let same = checkpoint_fingerprint(copy.path(), "hidden_layer=last").unwrap();
    assert_eq!(same, a, "the fingerprint is of the contents, not the path");
    let cfg = copy.path().join("generation_config.json");
    let mut text = std::fs::read_to_string(&cfg).unwrap();
    text.push(' ');
    std::fs::write(&cfg, text).unwrap();
    assert_ne!(
        checkpoint_fingerprint(copy.path(), "hidden_layer=last").unwrap(),
        a
    );
}

#[test]
fn a_corrupt_cache_entry_is_an_error_naming_the_file() {
    let model = qwen();
    let (_data, ds) = samples(1);
    let s = &ds.samples[0];
    let q = query(s, Some(Expert::Ofg)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cache = FeatureCache::open(dir.path(), "f", &Device::Cpu).unwrap();
    cache.encode(&model, &s.image, &q).unwrap();
    let entry = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .unwrap();
    std::fs::write(&entry, b"not safetensors").unwrap();
    let e = cache.encode(&model, &s.image, &q).unwrap_err().to_string();
    assert!(e.contains(&entry.display().to_string()), "{e}");
    assert!(e.contains("not a cached encoding"), "{e}");
}

/// A `train.toml` whose `[backbone]` is the tiny Qwen2.5-VL fixture, with
/// `stages` after the model sections.
fn frozen_config(dir: &Path, out: &str, resume: bool, stages: &str) -> PathBuf {
    let text = format!(
        r#"seed = 3
dataset = "data"
out = "{out}"
batch_size = 2
eval_samples = 4
resume = {resume}

[backbone]
kind = "qwen2_5_vl"
checkpoint = {checkpoint:?}

[model]
experts = ["pointing", "ofg"]
[model.adapter]
dim = 32
queries = 4
heads = 1
ffn = 64
max_positions = 512
[model.heads]
ofg_channels = 8
ofg_upsample = 4
waypoints = 8
vtg_dim = 32
vtg_heads = 2
initial_log_sigma = -3.0

{stages}"#,
        checkpoint = fixture().display().to_string()
    );
    let p = dir.join(format!("{out}.toml"));
    std::fs::write(&p, text).unwrap();
    p
}

/// The paper's head stages and GRPO on a frozen backbone.
const FROZEN_STAGES: &str = include_str!("fixtures/frozen_backbone_stages.toml");

#[test]
fn pvla_train_runs_the_stage_schedule_on_a_frozen_backbone_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    write_synthetic(&dir.path().join("data"), 4, 224, 168, 9).unwrap();
    let trainer = |out: &str, resume: bool| {
        let cfg =
            TrainConfig::load(&frozen_config(dir.path(), out, resume, FROZEN_STAGES)).unwrap();
        Trainer::new(cfg, &Device::Cpu).unwrap()
    };
    let mut whole = trainer("whole", false);
    let groups: Vec<String> = whole.model().groups().keys().cloned().collect();
    assert_eq!(
        groups,
        [
            "adapter",
            "head.ofg",
            "head.pointing",
            "queries.ofg",
            "queries.pointing"
        ],
        "only the heads train on a frozen backbone"
    );
    let summary = whole.run(&mut |_| {}).unwrap();
    assert_eq!(summary.final_loss.len(), 3);
    let ckpt = dir.path().join("whole/checkpoint");
    let heads: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ckpt.join("heads.json")).unwrap()).unwrap();
    assert_eq!(heads["kind"], "qwen2_5_vl");
    assert!(ckpt.join("head_ofg.safetensors").is_file());
    assert!(!ckpt.join("backbone.safetensors").exists());
    // The cache holds one entry per sample and query: 4 samples x 2 experts,
    // and the evaluation's 4 counterfactual OFG queries (naming the blue cup).
    let cached = std::fs::read_dir(dir.path().join("whole/features"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "safetensors")
        })
        .count();
    assert_eq!(cached, 12);

    // Stopped inside GRPO and resumed: the same losses as the whole run.
    trainer("parts", true)
        .run_limited(&mut |_| {}, Some(6))
        .unwrap();
    trainer("parts", true).run(&mut |_| {}).unwrap();
    assert_eq!(
        logged_losses(&dir.path().join("parts/log.jsonl")),
        logged_losses(&dir.path().join("whole/log.jsonl"))
    );

    // `pvla eval` reads the frozen checkpoint.
    let eval = dir.path().join("eval.toml");
    std::fs::write(
        &eval,
        "checkpoint = \"whole/checkpoint\"\ndataset = \"data\"\nheads = [\"pointing\", \"ofg\"]\n",
    )
    .unwrap();
    let rep = EvalConfig::load(&eval).unwrap().run(&Device::Cpu).unwrap();
    let names: Vec<&str> = rep.heads.iter().map(|h| h.head.as_str()).collect();
    assert_eq!(names, ["pointing", "ofg"]);
    assert!(rep.heads.iter().all(|h| h.pib.is_some()));
    // The text head is the released model's on such a backbone.
    std::fs::write(
        &eval,
        "checkpoint = \"whole/checkpoint\"\ndataset = \"data\"\nheads = [\"text\"]\n",
    )
    .unwrap();
    let e = EvalConfig::load(&eval)
        .unwrap()
        .run(&Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(e.contains("embodied_r1_text.toml"), "{e}");

    // A changed backbone checkpoint refuses the heads trained on the old one.
    let changed = copy_files(&fixture());
    let heads_json = ckpt.join("heads.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&heads_json).unwrap()).unwrap();
    v["checkpoint"] = serde_json::json!(changed.path());
    let gen_cfg = changed.path().join("generation_config.json");
    let mut g = std::fs::read_to_string(&gen_cfg).unwrap();
    g.push(' ');
    std::fs::write(&gen_cfg, g).unwrap();
    std::fs::write(&heads_json, v.to_string()).unwrap();
    let e = EvalConfig::load(&eval)
        .unwrap()
        .run(&Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(e.contains("the backbone changed, retrain the heads"), "{e}");
}

#[test]
fn a_frozen_run_refuses_backbone_stages_by_name() {
    let dir = tempfile::tempdir().unwrap();
    write_synthetic(&dir.path().join("data"), 2, 224, 168, 9).unwrap();
    let text_stage =
        "[[stage]]\nname = \"pretrain\"\nkind = \"text\"\nsteps = 1\ntrain = [\"backbone\"]\n";
    let e = TrainConfig::load(&frozen_config(dir.path(), "t", false, text_stage))
        .unwrap_err()
        .to_string();
    assert!(e.contains("stage[0] (pretrain).kind"), "{e}");
    let lora_stage =
        "[[stage]]\nname = \"lora\"\nexperts = [\"pointing\"]\ntrain = [\"backbone\"]\nsteps = 1\n";
    let cfg = TrainConfig::load(&frozen_config(dir.path(), "l", false, lora_stage)).unwrap();
    let Err(err) = Trainer::new(cfg, &Device::Cpu).unwrap().run(&mut |_| {}) else {
        panic!("a frozen backbone trained")
    };
    let e = err.to_string();
    assert!(
        e.contains("unknown parameter group `backbone`") && e.contains("head.pointing"),
        "{e}"
    );
}

/// Every training and evaluation config under `examples/train` parses and
/// validates (their data sets and checkpoints are made by the commands in
/// their headers, not here).
#[test]
fn the_example_training_configs_are_valid() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/train");
    let mut frozen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|x| x != "toml") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        if text.contains("[[stage]]") {
            let cfg =
                TrainConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            frozen += usize::from(cfg.backbone.is_some());
        } else {
            EvalConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        }
    }
    assert!(frozen >= 1, "no example trains heads on a frozen backbone");
}
