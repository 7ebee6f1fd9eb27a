//! The staged trainer end to end: config parsing, determinism, resume, eval.
#![allow(clippy::unwrap_used)]

mod common;

use common::logged_losses;

use pvla_training::dataset::write_synthetic;
use pvla_training::eval::EvalConfig;
use pvla_training::train::{Progress, TrainConfig, Trainer};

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

const STAGES: &str = include_str!("fixtures/all_experts_stages.toml");

fn write_config(dir: &std::path::Path, out: &str, resume: bool) -> std::path::PathBuf {
    config_with_stages(dir, out, resume, STAGES)
}

/// A config of the test model with `stages` as its schedule.
fn config_with_stages(
    dir: &std::path::Path,
    out: &str,
    resume: bool,
    stages: &str,
) -> std::path::PathBuf {
    let text = format!(
        "seed = 5\ndataset = \"data\"\nout = \"{out}\"\nbatch_size = 2\neval_every = 0\neval_samples = 2\nresume = {resume}\n{MODEL}\n{stages}"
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
            .run(&mut |_| {})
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
    // OFG picks, and every synthetic scene has another source to name; no
    // receptacle candidate there, so Pointing has no counterfactual.
    let counterfactual = rep.heads[1].counterfactual.unwrap();
    assert_eq!(counterfactual.samples, 4);
    assert!((0.0..=100.0).contains(&counterfactual.moved));
    assert!(rep.heads[0].counterfactual.is_none());
    assert!(rep.to_string().contains("counterfactual: 4 samples"));
    assert!(rep.to_string().contains("parse-fail%"));
}

/// A progress event in a line a test can compare.
fn describe(p: &Progress<'_>) -> String {
    match p {
        Progress::StageStarted {
            stage,
            steps,
            first,
        } => format!("start {stage} {first}/{steps}"),
        Progress::Step {
            stage, step, loss, ..
        } => format!("step {stage} {step} {loss}"),
        Progress::StageFinished { stage, loss } => format!("finished {stage} {loss}"),
        Progress::Stopped { stage, step } => format!("{stage} stopped at {step}"),
    }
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
    // The progress callback sees every stage and step, as the log does.
    let mut events = Vec::new();
    let whole = trainer("whole", false)
        .run(&mut |p| events.push(describe(&p)))
        .unwrap();
    let steps = events.iter().filter(|e| e.starts_with("step ")).count();
    assert_eq!(steps, 8);
    assert_eq!(events.iter().filter(|e| e.starts_with("start ")).count(), 4);
    let finished: Vec<String> = whole
        .final_loss
        .iter()
        .map(|(stage, loss)| format!("finished {stage} {loss}"))
        .collect();
    let reported: Vec<String> = events
        .iter()
        .filter(|e| e.starts_with("finished "))
        .cloned()
        .collect();
    assert_eq!(reported, finished);
    // 3 of the 8 steps: stops inside the second stage (2 steps per stage).
    let mut events = Vec::new();
    let partial = trainer("parts", true)
        .run_limited(&mut |p| events.push(describe(&p)), Some(3))
        .unwrap();
    assert_eq!(partial.final_loss.len(), 1);
    assert!(
        events.last().is_some_and(|e| e.ends_with("stopped at 1")),
        "{events:?}"
    );
    assert_eq!(logged_losses(&dir.path().join("parts/log.jsonl")).len(), 3);
    assert!(
        dir.path()
            .join("parts/checkpoint/optimizer.safetensors")
            .exists()
    );
    // Then 4 more: stops inside the last stage (GRPO), whose KL reference
    // must come back from the checkpoint, not from the half-trained head.
    trainer("parts", true)
        .run_limited(&mut |_| {}, Some(4))
        .unwrap();
    assert!(
        dir.path()
            .join("parts/checkpoint/grpo_reference.safetensors")
            .exists()
    );
    trainer("parts", true).run(&mut |_| {}).unwrap();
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

/// A config of the test model with one warm-up stage, drawing from `datasets`
/// (a TOML array, or none for the run's `dataset`).
fn pooled_config(dir: &std::path::Path, out: &str, datasets: Option<&str>) -> std::path::PathBuf {
    let datasets = datasets.map_or(String::new(), |d| format!("datasets = {d}\n"));
    let stage = format!(
        "[[stage]]\nname = \"warmup\"\nexperts = [\"ofg\"]\ntrain = [\"adapter\", \"queries\", \"head\"]\nsteps = 3\n{datasets}"
    );
    config_with_stages(dir, out, false, &stage)
}

#[test]
fn a_stage_draws_from_the_data_sets_it_names() {
    let dir = tempfile::tempdir().unwrap();
    write_synthetic(&dir.path().join("data"), 6, 32, 24, 3).unwrap();
    write_synthetic(&dir.path().join("extra"), 4, 32, 24, 9).unwrap();
    let trainer = |out: &str, datasets: Option<&str>| {
        let cfg = TrainConfig::load(&pooled_config(dir.path(), out, datasets)).unwrap();
        Trainer::new(cfg, &candle_core::Device::Cpu)
    };
    let counts = |t: &Trainer| -> Vec<usize> { t.stage_data(0).iter().map(|d| d.1).collect() };
    // The run's own data set is read once, whichever way a stage spells it.
    let pooled = trainer("pooled", Some("[\"./data\", \"extra\"]")).unwrap();
    assert_eq!(counts(&pooled), [6, 4]);
    assert!(pooled.stage_data(1).is_empty());
    let default = trainer("default", None).unwrap();
    assert_eq!(counts(&default), [6]);
    // The batches come from the pool: a stage on `extra` alone trains on
    // other samples than one on the run's data set, deterministically.
    let run = |out: &str, datasets: Option<&str>| {
        trainer(out, datasets).unwrap().run(&mut |_| {}).unwrap();
        logged_losses(&dir.path().join(out).join("log.jsonl"))
    };
    let on_data = run("on_data", None);
    let on_extra = run("on_extra", Some("[\"extra\"]"));
    assert_eq!(on_extra, run("on_extra_again", Some("[\"extra\"]")));
    assert_eq!(on_data.len(), 3);
    assert_ne!(on_data, on_extra);
    // A missing directory is named; one listed twice is refused by key, however spelt.
    let err = trainer("missing", Some("[\"nowhere\"]"))
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("nowhere"), "{err}");
    let err = trainer("twice", Some("[\"extra\", \"./extra\"]"))
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("stage[0] (warmup).datasets") && err.contains("already lists"),
        "{err}"
    );
}
