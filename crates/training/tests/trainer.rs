//! The staged trainer end to end: config parsing, determinism, resume, eval.
#![allow(clippy::unwrap_used)]

mod common;

use common::logged_losses;

use pvla_training::dataset::write_synthetic;
use pvla_training::eval::EvalConfig;
use pvla_training::train::{TrainConfig, Trainer};

const MODEL: &str = r#"
[model]
experts = ["pointing", "ofg", "vtg", "attention"]
[model.backbone]
image_width = 32
image_height = 24
patch_size = 8
vision_hidden = 16
vision_layers = 1
vision_heads = 2
hidden = 32
layers = 2
heads = 2
ffn = 64
max_positions = 220
hidden_layer = 2
lora = { rank = 2, alpha = 4.0 }
[model.adapter]
dim = 32
queries = 8
heads = 1
ffn = 64
max_positions = 220
[model.heads]
ofg_channels = 8
ofg_upsample = 2
waypoints = 8
vtg_dim = 32
vtg_heads = 2
initial_log_sigma = -3.0
"#;

const STAGES: &str = r#"
[[stage]]
name = "pretrain"
kind = "text"
steps = 2
train = ["backbone"]

[[stage]]
name = "warmup"
experts = ["pointing", "ofg", "vtg", "attention"]
train = ["adapter", "queries", "head"]
steps = 2

[[stage]]
name = "lora"
experts = ["pointing", "ofg"]
train = ["lora"]
steps = 2

[[stage]]
name = "grpo"
kind = "grpo"
experts = ["pointing"]
train = ["head.pointing"]
steps = 2
grpo = { samples = 4 }
"#;

fn write_config(dir: &std::path::Path, out: &str, resume: bool) -> std::path::PathBuf {
    let text = format!(
        "seed = 5\ndataset = \"data\"\nout = \"{out}\"\nbatch_size = 2\neval_every = 0\neval_samples = 2\nresume = {resume}\n{MODEL}\n{STAGES}"
    );
    let p = dir.join(format!("{out}.toml"));
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn a_run_is_deterministic_resumable_and_evaluable() {
    let dir = tempfile::tempdir().unwrap();
    write_synthetic(&dir.path().join("data"), 4, 32, 24, 3).unwrap();
    let run = |out: &str, resume: bool| {
        let cfg = TrainConfig::load(&write_config(dir.path(), out, resume)).unwrap();
        Trainer::new(cfg, &candle_core::Device::Cpu)
            .unwrap()
            .run(false)
            .unwrap()
    };
    let a = run("a", false);
    run("b", false);
    let la = logged_losses(&dir.path().join("a/log.jsonl"));
    assert_eq!(la.len(), 8);
    assert_eq!(la, logged_losses(&dir.path().join("b/log.jsonl")));
    assert_eq!(a.final_loss.len(), 4);
    // Resuming a finished run trains nothing more.
    let resumed = run("a", true);
    assert!(resumed.final_loss.is_empty());
    assert_eq!(logged_losses(&dir.path().join("a/log.jsonl")).len(), 8);
    // The checkpoint evaluates with every head kind.
    let eval = dir.path().join("eval.toml");
    std::fs::write(
        &eval,
        "checkpoint = \"a/checkpoint\"\ndataset = \"data\"\nmax_new_tokens = 4\n",
    )
    .unwrap();
    let rep = EvalConfig::load(&eval)
        .unwrap()
        .run(&candle_core::Device::Cpu)
        .unwrap();
    let heads: Vec<&str> = rep.heads.iter().map(|h| h.head.as_str()).collect();
    assert_eq!(heads, ["pointing", "ofg", "vtg", "attention", "text"]);
    assert!(rep.heads[2].ade.is_some() && rep.heads[4].parse_failure_rate.is_some());
    assert!(rep.to_string().contains("parse-fail%"));
}

/// A run stopped mid-stage and resumed takes exactly the steps of the
/// uninterrupted run: same batches, same weights, same AdamW moments.
#[test]
fn a_run_stopped_mid_stage_resumes_exactly() {
    let dir = tempfile::tempdir().unwrap();
    write_synthetic(&dir.path().join("data"), 4, 32, 24, 3).unwrap();
    let trainer = |out: &str, resume: bool| {
        let cfg = TrainConfig::load(&write_config(dir.path(), out, resume)).unwrap();
        Trainer::new(cfg, &candle_core::Device::Cpu).unwrap()
    };
    trainer("whole", false).run(false).unwrap();
    // 3 of the 8 steps: stops inside the second stage (2 steps per stage).
    let partial = trainer("parts", true).run_limited(false, Some(3)).unwrap();
    assert_eq!(partial.final_loss.len(), 1);
    assert_eq!(logged_losses(&dir.path().join("parts/log.jsonl")).len(), 3);
    assert!(
        dir.path()
            .join("parts/checkpoint/optimizer.safetensors")
            .exists()
    );
    // Then 4 more: stops inside the last stage (GRPO), whose KL reference
    // must come back from the checkpoint, not from the half-trained head.
    trainer("parts", true).run_limited(false, Some(4)).unwrap();
    assert!(
        dir.path()
            .join("parts/checkpoint/grpo_reference.safetensors")
            .exists()
    );
    trainer("parts", true).run(false).unwrap();
    assert_eq!(
        logged_losses(&dir.path().join("parts/log.jsonl")),
        logged_losses(&dir.path().join("whole/log.jsonl"))
    );
}

#[test]
fn bad_configs_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("t.toml");
    let base = "dataset = \"d\"\nout = \"o\"\n";
    std::fs::write(&p, format!("{base}[[stage]]\nname = \"s\"\nkind = \"grpo\"\nexperts = [\"pointing\"]\ntrain = [\"adapter\"]\nsteps = 1\n")).unwrap();
    let err = TrainConfig::load(&p).unwrap_err().to_string();
    assert!(
        err.contains("stage[0] (s).train") && err.contains("pointing head only"),
        "{err}"
    );
    std::fs::write(
        &p,
        format!(
            "{base}[[stage]]\nname = \"s\"\nexperts = [\"laser\"]\ntrain = [\"head\"]\nsteps = 1\n"
        ),
    )
    .unwrap();
    let err = TrainConfig::load(&p).unwrap_err().to_string();
    assert!(err.contains("t.toml") && err.contains("laser"), "{err}");
    std::fs::write(&p, format!("{base}batch_size = 0\n[[stage]]\nname = \"s\"\nexperts = [\"ofg\"]\ntrain = [\"head\"]\nsteps = 1\n")).unwrap();
    assert!(
        TrainConfig::load(&p)
            .unwrap_err()
            .to_string()
            .contains("batch_size = 0")
    );
}
