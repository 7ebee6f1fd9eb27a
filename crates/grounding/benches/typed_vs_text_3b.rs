//! Typed readout vs text decoding on a Qwen2.5-VL-3B-shaped backbone
//! (criterion, CPU, random weights: no download; the costs depend on the
//! shapes, not the values).
//!
//! The model has Qwen2.5-VL-3B's sizes (REFERENCE.md: LLM 2048 wide, 36
//! layers, 16 heads / 2 KV heads, FFN 11008, vocabulary 151936; vision 32
//! blocks 1280 wide, window attention, the 2x2 merger) and Embodied-R1's
//! evaluation image sizing (min_pixels 256*28*28, max_pixels 1605632). The
//! image is a 640x480 observation (Bridge/SimplerEnv), or
//! `PVLA_LATENCY_IMAGE=WxH`. The tokenizer is the tiny fixture's (Qwen's
//! special tokens, a small BPE), so prompts tokenize into more tokens than
//! Qwen's vocabulary would give; the bench prints the sequence lengths.
//!
//! Measured, each on the same image:
//! * `typed_ofg_pick`: one encode of the PICK query (the pipeline's
//!   template, no answer format) + the adapter and the OFG head + the peak;
//! * `heads_only/{ofg,pointing}`: the adapter and head alone on that
//!   encoding (so PLACE <- Pointing = the encode + its head);
//! * `text_prefill`: Embodied-R1's OFG prompt with its reasoning-format
//!   suffix through the model with a KV cache, up to the first token;
//! * `text_decode_step/{16,64,256}`: one greedy token (pick + one LM step)
//!   with 16, 64 and 256 generated tokens already in the cache.
//!
//! Text decoding of N tokens costs the prefill plus N steps; the ratio
//! against the typed readout per N is in crates/grounding/README.md with the
//! figures of one run (`cargo bench -p pvla-grounding --bench typed_vs_text_3b`,
//! about 25 minutes and 16 GB of memory on 2 cores).
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::VarBuilder;
use candle_nn::init::Init;
use candle_nn::var_builder::SimpleBackend;
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use image::RgbImage;
use pvla_backbone::qwen2_5_vl::chat::ChatTokenizer;
use pvla_backbone::qwen2_5_vl::{
    PreprocessorConfig, Qwen25Vl, Qwen25VlConfig, Qwen25VlOptions, TensorLayout,
};
use pvla_backbone::{Backbone, BackboneOutput, BatchedOutput, Expert};
use pvla_grounding::adapter::AdapterConfig;
use pvla_grounding::heads::HeadsConfig;
use pvla_grounding::typed::{BackboneWidths, TypedHeads};

/// Random weights made on request and kept by the model alone (a `VarMap`
/// would hold a second reference to every tensor the model copies, which a
/// 3B model cannot afford in 24 GB). Values are irrelevant to the timings;
/// constants keep their hint (RMSNorm gains 1), the rest are N(0, 0.02).
struct RandomWeights;

impl SimpleBackend for RandomWeights {
    fn get(
        &self,
        shape: Shape,
        _name: &str,
        init: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        match init {
            Init::Const(v) => Tensor::full(v as f32, shape, dev)?.to_dtype(dtype),
            _ => Tensor::randn(0f32, 0.02, shape, dev)?.to_dtype(dtype),
        }
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("{name}: random weights need a shape")
    }

    fn contains_tensor(&self, _name: &str) -> bool {
        true
    }
}

fn fixture_tokenizer() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../backbone/tests/fixtures/qwen2_5_vl/model_single/tokenizer.json")
}

/// Qwen2.5-VL-3B's config.json (flat layout) with the fixture tokenizer's
/// special-token ids.
fn config_3b(ids: &serde_json::Value) -> Qwen25VlConfig {
    let text = serde_json::json!({
        "model_type": "qwen2_5_vl",
        "hidden_size": 2048,
        "intermediate_size": 11008,
        "num_hidden_layers": 36,
        "num_attention_heads": 16,
        "num_key_value_heads": 2,
        "hidden_act": "silu",
        "rms_norm_eps": 1e-6,
        "rope_theta": 1000000.0,
        "rope_scaling": {"type": "mrope", "mrope_section": [16, 24, 24]},
        "vocab_size": 151936,
        "tie_word_embeddings": true,
        "image_token_id": ids["image_pad"],
        "video_token_id": ids["video_pad"],
        "vision_start_token_id": ids["vision_start"],
        "vision_end_token_id": ids["vision_end"],
        "vision_config": {
            "depth": 32,
            "hidden_act": "silu",
            "hidden_size": 1280,
            "intermediate_size": 3420,
            "num_heads": 16,
            "in_chans": 3,
            "out_hidden_size": 2048,
            "patch_size": 14,
            "spatial_merge_size": 2,
            "spatial_patch_size": 14,
            "window_size": 112,
            "fullatt_block_indexes": [7, 15, 23, 31],
            "temporal_patch_size": 2
        }
    });
    Qwen25VlConfig::from_json_str(&text.to_string(), Path::new("<Qwen2.5-VL-3B shape>")).unwrap()
}

fn image() -> RgbImage {
    let (w, h) = match std::env::var("PVLA_LATENCY_IMAGE") {
        Ok(s) => {
            let (w, h) = s.split_once('x').expect("PVLA_LATENCY_IMAGE is WxH");
            (w.parse().unwrap(), h.parse().unwrap())
        }
        Err(_) => (640, 480),
    };
    RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            (x * 255 / w) as u8,
            (y * 255 / h) as u8,
            ((x ^ y) & 0xff) as u8,
        ])
    })
}

/// Embodied-R1's OFG prompt with its shared answer-format suffix (REFERENCE.md).
const TEXT_PROMPT: &str = "Please provide the 2D points coordinate of the region this sentence describes: \
    the handle of the spoon. The results are presented in a format <point>[[x1,y1], [x2,y2], ...]</point>. \
    You FIRST think about the reasoning process as an internal monologue and then provide the final answer. \
    The reasoning process and answer are enclosed within <think> </think> and <answer> </answer> tags. \
    The answer consists only of several coordinate points, with the overall format being: \
    <think> reasoning process here </think><answer><point>[[x1, y1], [x2, y2], ...]</point></answer>";
/// The pipeline's PICK query (the default template).
const TYPED_QUERY: &str = "put the spoon on the towel. Pick up the spoon.";

fn bench(c: &mut Criterion) {
    let device = Device::Cpu;
    let tok_path = fixture_tokenizer();
    let tok: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&tok_path).unwrap()).unwrap();
    let id = |token: &str| {
        tok["added_tokens"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["content"] == token)
            .map(|t| t["id"].clone())
            .unwrap()
    };
    let ids = serde_json::json!({
        "image_pad": id("<|image_pad|>"),
        "video_pad": id("<|video_pad|>"),
        "vision_start": id("<|vision_start|>"),
        "vision_end": id("<|vision_end|>"),
    });
    let cfg = config_3b(&ids);
    let tokenizer = ChatTokenizer::from_file(&tok_path, &cfg).unwrap();
    let preprocessor = PreprocessorConfig {
        min_pixels: 256 * 28 * 28,
        max_pixels: 1_605_632,
        ..PreprocessorConfig::default()
    };
    let vb = VarBuilder::from_backend(Box::new(RandomWeights), DType::F32, device.clone());
    let model = Qwen25Vl::new(
        cfg,
        preprocessor,
        tokenizer,
        vb,
        TensorLayout::ORIGINAL,
        &Qwen25VlOptions::default(),
    )
    .unwrap();
    let heads = TypedHeads::new(
        AdapterConfig {
            dim: 256,
            ffn: 512,
            max_positions: 4096,
            ..AdapterConfig::default()
        },
        &HeadsConfig::default(),
        &[Expert::Pointing, Expert::Ofg],
        BackboneWidths {
            hidden_size: 2048,
            visual_channels: 2048,
        },
        0,
        &device,
    )
    .unwrap();
    let image = image();
    let typed = |e: Expert, enc: &BatchedOutput| {
        let out = heads.forward(enc, e).unwrap();
        let (_, _, gh, gw) = enc.visual_features.dims4().unwrap();
        TypedHeads::decode(&out, (gh, gw), (image.width(), image.height())).unwrap()
    };
    let encoding =
        BackboneOutput::batch(&[model.encode(&image, TYPED_QUERY, None).unwrap()]).unwrap();
    let prefill = model.start_decoding(&image, TEXT_PROMPT, 1.05).unwrap();
    eprintln!(
        "typed_vs_text_3b: {}x{} image; typed sequence {} tokens ({} visual); text prompt {} tokens",
        image.width(),
        image.height(),
        encoding.hidden.dim(1).unwrap(),
        encoding.visual_range.len(),
        prefill.cached()
    );

    let mut g = c.benchmark_group("typed_vs_text_3b");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(1))
        .measurement_time(Duration::from_secs(1));
    g.bench_function("typed_ofg_pick", |b| {
        b.iter(|| {
            let enc =
                BackboneOutput::batch(&[model.encode(&image, TYPED_QUERY, None).unwrap()]).unwrap();
            typed(Expert::Ofg, &enc)
        })
    });
    for e in [Expert::Ofg, Expert::Pointing] {
        g.bench_function(format!("heads_only/{e}"), |b| {
            b.iter(|| typed(e, &encoding))
        });
    }
    g.bench_function("text_prefill", |b| {
        b.iter(|| {
            let d = model.start_decoding(&image, TEXT_PROMPT, 1.05).unwrap();
            d.pick().unwrap()
        })
    });
    let mut decoder = prefill;
    let mut generated = 0;
    for n in [16usize, 64, 256] {
        while generated < n {
            let t = decoder.pick().unwrap();
            decoder.advance(t).unwrap();
            generated += 1;
        }
        g.bench_function(format!("text_decode_step/{n}"), |b| {
            b.iter_batched(
                || decoder.clone(),
                |mut d| {
                    let t = d.pick().unwrap();
                    d.advance(t).unwrap();
                    d
                },
                BatchSize::PerIteration,
            )
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
