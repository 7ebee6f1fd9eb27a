//! Grounding latency and training throughput (criterion).
//!
//! * `readout_vs_text`: per-sample latency of the shipped model
//!   (`assets/bridge-model`) answering the same place query two ways, on
//!   WidowX-sim scenes at its input size: the typed readout (backbone +
//!   adapter + Pointing head) against its text baseline decoding an
//!   Embodied-R1 answer greedily until EOS (at most 32 tokens, as `pvla
//!   run`'s text heads). The ratio of the two medians is the figure of merit;
//!   the setup prints the tokens the text side decoded.
//! * `heads_only`: each head given precomputed H_mm (batch 1).
//! * `train_step`: one supervised optimizer step of the Pointing expert over a
//!   batch (throughput in samples per second).
#![allow(clippy::unwrap_used)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pointing_vla::backbone::Expert;
use pointing_vla::backbone::embedded::DecodeOptions;
use pointing_vla::backbone::tokenizer::Tokenizer;
use pointing_vla::contracts::TextOutput;
use pointing_vla::grounding::losses::LossWeights;
use pointing_vla::grounding::model::{GroundingModel, ModelConfig};
use pointing_vla::grounding::text_baseline;
use pointing_vla::training::dataset::{Dataset, Sample, write_synthetic};
use pointing_vla::training::objective::{expert_loss, prompts};
use pointing_vla::training::train::{optimizer_step, trainable_vars};

struct Fixture {
    _dir: tempfile::TempDir,
    data: Dataset,
    model: GroundingModel,
}

fn fixture() -> Fixture {
    let cfg = ModelConfig::default();
    let dir = tempfile::tempdir().expect("tempdir");
    write_synthetic(
        dir.path(),
        16,
        cfg.backbone.image_width,
        cfg.backbone.image_height,
        7,
    )
    .expect("dataset");
    let data = Dataset::load(dir.path(), None, cfg.heads.waypoints).expect("load");
    let corpus = data.corpus().unwrap();
    let tok = Tokenizer::build(corpus.iter().map(String::as_str), 1, 4096);
    let model = GroundingModel::new(cfg, tok, 0, &candle_core::Device::Cpu).expect("model");
    Fixture {
        _dir: dir,
        data,
        model,
    }
}

/// The shipped model and `n` WidowX-sim scenes (seed 9, none of training's
/// draws) at its input size.
fn shipped(n: u32) -> Fixture {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = GroundingModel::load(&root.join("assets/bridge-model"), &candle_core::Device::Cpu)
        .expect("assets/bridge-model");
    let cfg = model.config().clone();
    let dir = tempfile::tempdir().expect("tempdir");
    let size = (cfg.backbone.image_width, cfg.backbone.image_height);
    let mix = pvla_datagen::SceneMix::default();
    pvla_datagen::generate(dir.path(), n, 9, size, mix, 2, |_| {}).expect("scenes");
    let data = Dataset::load(dir.path(), None, cfg.heads.waypoints).expect("load");
    Fixture {
        _dir: dir,
        data,
        model,
    }
}

fn readout_vs_text(c: &mut Criterion) {
    let f = shipped(4);
    let samples: Vec<&Sample> = f.data.samples.iter().collect();
    // Both sides answer the place query Pointing is trained on.
    let queries: Vec<String> = samples
        .iter()
        .map(|s| prompts(&[s], Expert::Pointing).unwrap().remove(0))
        .collect();
    let text_prompts: Vec<String> = queries
        .iter()
        .map(|q| text_baseline::slot_prompt(q, TextOutput::Point))
        .collect();
    let opts = DecodeOptions {
        max_new_tokens: 32,
        ..DecodeOptions::default()
    };
    let decoded: Vec<usize> = samples
        .iter()
        .zip(&text_prompts)
        .map(|(s, p)| {
            f.model
                .backbone()
                .generate_with(&s.image, p, opts)
                .expect("generate")
                .generated_tokens
        })
        .collect();
    println!("readout_vs_text: the text baseline decodes {decoded:?} tokens on the 4 scenes");
    let mut g = c.benchmark_group("readout_vs_text");
    g.sample_size(20);
    g.bench_function("typed_pointing", |b| {
        b.iter(|| {
            for (s, q) in samples.iter().zip(&queries) {
                f.model
                    .predict(&[&s.image], &[q.as_str()], Expert::Pointing)
                    .expect("predict");
            }
        })
    });
    g.bench_function("text_decoding", |b| {
        b.iter(|| {
            for (s, p) in samples.iter().zip(&text_prompts) {
                f.model
                    .backbone()
                    .generate_with(&s.image, p, opts)
                    .expect("generate");
            }
        })
    });
    g.finish();
}

fn heads_only(c: &mut Criterion) {
    let f = fixture();
    let s = &f.data.samples[0];
    let mut g = c.benchmark_group("heads_only");
    for e in Expert::ALL {
        let ps = prompts(&[s], e).unwrap();
        let enc = f
            .model
            .encode(&[&s.image], &[ps[0].as_str()], e)
            .expect("encode");
        g.bench_function(e.as_str(), |b| {
            b.iter(|| {
                f.model
                    .decode(&f.model.heads_forward(&enc, e).expect("head"))
                    .expect("decode")
            })
        });
    }
    g.finish();
}

fn train_step(c: &mut Criterion) {
    let f = fixture();
    let batch: Vec<&Sample> = f.data.samples.iter().collect();
    let groups: Vec<String> = f.model.groups().keys().cloned().collect();
    let vars = trainable_vars(f.model.groups(), &groups);
    let mut opt = candle_nn::AdamW::new_lr(vars.clone(), 1e-4).expect("optimizer");
    let mut g = c.benchmark_group("train_step");
    g.sample_size(10);
    g.throughput(Throughput::Elements(batch.len() as u64));
    g.bench_function("pointing_all_groups", |b| {
        b.iter(|| {
            let loss = expert_loss(&f.model, &batch, Expert::Pointing, &LossWeights::default())
                .expect("loss");
            optimizer_step(&mut opt, &vars, &loss, 1.0).expect("step")
        })
    });
    g.finish();
}

criterion_group!(benches, readout_vs_text, heads_only, train_step);
criterion_main!(benches);
