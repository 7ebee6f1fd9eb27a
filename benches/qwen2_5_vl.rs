//! Qwen2.5-VL backbone on the CPU (criterion), on the tiny reference fixture
//! model of `crates/backbone/tests/fixtures/qwen2_5_vl` (197k parameters).
//!
//! * `encode`: one `Backbone::encode` (preprocessing, vision tower, language
//!   model) of the 40x30 image (6 visual tokens, 240-token sequence) and of the
//!   300x200 image (54 visual tokens over 6 attention windows, 254 tokens).
//! * `generate`: 16 greedy tokens with the KV cache after the 40x30 prompt
//!   (throughput in tokens per second, prefill included), against the same
//!   prompt's encode alone, so the ratio isolates the 16 decoding steps.
//!
//! The real 3B model is not available here; see crates/backbone/README.md.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pointing_vla::backbone::Backbone;
use pointing_vla::backbone::qwen2_5_vl::{Qwen25Vl, Qwen25VlOptions, open_qwen2_5_vl};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/backbone/tests/fixtures/qwen2_5_vl")
}

fn load(model: &str, case: &str) -> (Qwen25Vl, image::RgbImage, String) {
    let model = open_qwen2_5_vl(&fixtures().join(model), Qwen25VlOptions::default())
        .expect("fixture model");
    let dir = fixtures().join(case);
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("reference.json")).expect("reference.json"),
    )
    .expect("json");
    let image = image::open(dir.join("image.png")).expect("image").to_rgb8();
    (
        model,
        image,
        meta["prompt"].as_str().expect("prompt").to_string(),
    )
}

fn bench(c: &mut Criterion) {
    let small = load("model_sharded", "case_small");
    let large = load("model_single", "case_large");

    let mut g = c.benchmark_group("qwen2_5_vl_encode");
    for (name, (model, image, prompt)) in [("40x30", &small), ("300x200", &large)] {
        g.bench_function(name, |b| {
            b.iter(|| model.encode(image, prompt, None).expect("encode"))
        });
    }
    g.finish();

    let (model, image, prompt) = &small;
    let tokens = model
        .generate_ids(image, prompt, 16, 1.05)
        .expect("generate")
        .len();
    let mut g = c.benchmark_group("qwen2_5_vl_generate");
    g.throughput(Throughput::Elements(tokens as u64));
    g.bench_function("16_tokens_kv_cache", |b| {
        b.iter(|| {
            model
                .generate_ids(image, prompt, 16, 1.05)
                .expect("generate")
        })
    });
    g.throughput(Throughput::Elements(1));
    g.bench_function("prefill_only", |b| {
        b.iter(|| {
            model
                .generate_ids(image, prompt, 1, 1.05)
                .expect("generate")
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
