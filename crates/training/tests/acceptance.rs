//! Acceptance tests of issue 6: heads overfit, GRPO fixes an offset head,
//! checkpoints round-trip and reject bad files, bad inputs are errors.
#![allow(clippy::unwrap_used)]

use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use pvla_backbone::embedded::{DecodeOptions, EmbeddedConfig};
use pvla_backbone::lora::LoraConfig;
use pvla_backbone::tokenizer::Tokenizer;
use pvla_backbone::{Backbone, Expert, TextGenerator};
use pvla_grounding::adapter::AdapterConfig;
use pvla_grounding::heads::HeadsConfig;
use pvla_grounding::losses::LossWeights;
use pvla_grounding::metrics::point_in_box;
use pvla_grounding::model::{GroundingModel, ModelConfig, Prediction};
use pvla_training::dataset::{Dataset, Sample, write_synthetic};
use pvla_training::eval::{HeadKind, evaluate};
use pvla_training::grpo::GrpoConfig;
use pvla_training::objective::{expert_loss, prompts, target_region, text_loss};
use pvla_training::train::{grpo_step_loss, optimizer_step, snapshot_pointing, trainable_vars};

const W: u32 = 64;
const H: u32 = 48;

fn model_config() -> ModelConfig {
    ModelConfig {
        backbone: EmbeddedConfig {
            image_width: W,
            image_height: H,
            patch_size: 8,
            vision_hidden: 24,
            vision_layers: 1,
            vision_heads: 2,
            hidden: 32,
            layers: 2,
            heads: 2,
            ffn: 64,
            max_positions: 256,
            hidden_layer: 2,
            lora: LoraConfig {
                rank: 2,
                alpha: 4.0,
            },
        },
        adapter: AdapterConfig {
            dim: 32,
            queries: 8,
            heads: 1,
            ffn: 64,
            max_positions: 256,
        },
        heads: HeadsConfig {
            ofg_channels: 8,
            ofg_upsample: 2,
            ofg_pixel_channels: 0,
            waypoints: 8,
            vtg_dim: 32,
            vtg_heads: 2,
            initial_log_sigma: -3.0,
            ..HeadsConfig::default()
        },
        experts: Expert::ALL.to_vec(),
        text_lora: false,
        phrasings: Default::default(),
    }
}

fn dataset(n: usize, seed: u64) -> (tempfile::TempDir, Dataset) {
    let dir = tempfile::tempdir().unwrap();
    write_synthetic(dir.path(), n, W, H, seed).unwrap();
    let ds = Dataset::load(dir.path(), None, 8).unwrap();
    (dir, ds)
}

fn model_for(ds: &Dataset, seed: u64) -> GroundingModel {
    let corpus = ds.corpus().unwrap();
    let tok = Tokenizer::build(corpus.iter().map(String::as_str), 1, 512);
    GroundingModel::new(model_config(), tok, seed, &Device::Cpu).unwrap()
}

fn all_groups(model: &GroundingModel) -> Vec<String> {
    model.groups().keys().cloned().collect()
}

/// AdamW without weight decay: the tests judge a loss, not a regulariser.
fn adamw(vars: &[candle_core::Var], lr: f64) -> AdamW {
    let params = ParamsAdamW {
        lr,
        weight_decay: 0.0,
        ..Default::default()
    };
    AdamW::new(vars.to_vec(), params).unwrap()
}

/// `steps` AdamW steps at 5e-3 of expert `e`'s default objective on every group.
fn fit_all(model: &GroundingModel, batch: &[&Sample], e: Expert, steps: usize) -> (f32, f32) {
    let groups = all_groups(model);
    fit(
        model,
        batch,
        e,
        &groups,
        steps,
        5e-3,
        &LossWeights::default(),
    )
}

fn fit(
    model: &GroundingModel,
    batch: &[&Sample],
    e: Expert,
    groups: &[String],
    steps: usize,
    lr: f64,
    w: &LossWeights,
) -> (f32, f32) {
    let vars = trainable_vars(model.groups(), groups);
    let mut opt = adamw(&vars, lr);
    let first = expert_loss(model, batch, e, w)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    let mut last = first;
    for _ in 0..steps {
        let loss = expert_loss(model, batch, e, w).unwrap();
        last = loss.to_scalar::<f32>().unwrap();
        optimizer_step(&mut opt, &vars, &loss, 1.0).unwrap();
    }
    (first, last)
}

/// `steps` AdamW steps of the text baseline's LM loss on `groups`.
fn fit_text(model: &GroundingModel, batch: &[&Sample], groups: &[String], steps: usize, lr: f64) {
    let vars = trainable_vars(model.groups(), groups);
    assert!(!vars.is_empty(), "no variables in {groups:?}");
    let mut opt = adamw(&vars, lr);
    for _ in 0..steps {
        let loss = text_loss(model, batch).unwrap();
        optimizer_step(&mut opt, &vars, &loss, 1.0).unwrap();
    }
}

fn predictions(model: &GroundingModel, batch: &[&Sample], e: Expert) -> Vec<Prediction> {
    let images: Vec<_> = batch.iter().map(|s| &s.image).collect();
    let ps = prompts(batch, e).unwrap();
    let pr: Vec<&str> = ps.iter().map(String::as_str).collect();
    model.predict(&images, &pr, e).unwrap()
}

fn pib(model: &GroundingModel, batch: &[&Sample], e: Expert) -> f64 {
    let preds = predictions(model, batch, e);
    let hits = preds
        .iter()
        .zip(batch)
        .filter(|(p, s)| point_in_box(p.point(), target_region(s, Some(e)).0))
        .count();
    100.0 * hits as f64 / batch.len() as f64
}

#[test]
fn pointing_head_overfits_a_tiny_batch() {
    let (_d, ds) = dataset(4, 11);
    let model = model_for(&ds, 1);
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    let (first, last) = fit_all(&model, &batch, Expert::Pointing, 200);
    assert!(
        last < 1e-3 && last < first / 20.0,
        "pointing loss {first} -> {last}"
    );
    assert_eq!(pib(&model, &batch, Expert::Pointing), 100.0);
}

/// Pointing's pixel path (a heatmap at 2x the patch grid with a pixel skip,
/// read by soft-argmax) trains with the same objective plus its heatmap term.
#[test]
fn pointing_pixel_path_overfits_a_tiny_batch() {
    let (_d, ds) = dataset(4, 13);
    let mut cfg = model_config();
    cfg.heads.pointing_upsample = 2;
    cfg.heads.pointing_channels = 8;
    cfg.heads.pointing_pixel_channels = 4;
    let corpus = ds.corpus().unwrap();
    let tok = Tokenizer::build(corpus.iter().map(String::as_str), 1, 512);
    let model = GroundingModel::new(cfg, tok, 3, &Device::Cpu).unwrap();
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    let (first, last) = fit_all(&model, &batch, Expert::Pointing, 150);
    // The heatmap term's floor is the Gaussian target's entropy (about 3.6
    // nats at sigma 1.5 cells), so judge the points themselves.
    assert!(last < first, "pointing pixel path loss {first} -> {last}");
    assert_eq!(pib(&model, &batch, Expert::Pointing), 100.0);
    for (s, p) in batch
        .iter()
        .zip(predictions(&model, &batch, Expert::Pointing))
    {
        let (p, t) = (p.point(), s.record.place_point);
        let err = (p[0] - t[0]).hypot(p[1] - t[1]);
        assert!(err < 0.03, "sample {}: {p:?} vs {t:?}", s.record.id);
    }
}

#[test]
fn ofg_head_overfits_a_tiny_batch() {
    let (_d, ds) = dataset(4, 12);
    let model = model_for(&ds, 2);
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    // The Gaussian keypoint objective alone: it can reach zero (the class-balanced mask BCE
    // and the ranking hinge have positive floors on a coarse heatmap).
    let w = LossWeights {
        ofg_mask: 0.0,
        rank: 0.0,
        suppress: 0.0,
        ..LossWeights::default()
    };
    let (first, last) = fit(
        &model,
        &batch,
        Expert::Ofg,
        &all_groups(&model),
        80,
        5e-3,
        &w,
    );
    assert!(
        last < 2e-3 && last < first / 10.0,
        "ofg loss {first} -> {last}"
    );
    assert_eq!(pib(&model, &batch, Expert::Ofg), 100.0);
    // The full source-conditioned objective (mask BCE, ranking, suppression) also descends.
    let (first, last) = fit(
        &model,
        &batch,
        Expert::Ofg,
        &all_groups(&model),
        30,
        2e-3,
        &LossWeights::default(),
    );
    assert!(last < first, "full ofg loss {first} -> {last}");
}

#[test]
fn vtg_head_overfits_a_tiny_batch() {
    let (_d, ds) = dataset(4, 13);
    let model = model_for(&ds, 3);
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    let (first, last) = fit_all(&model, &batch, Expert::Vtg, 100);
    assert!(
        last < 1e-3 && last < first / 20.0,
        "vtg loss {first} -> {last}"
    );
    let rep = evaluate(&model, &batch, &[HeadKind::Typed(Expert::Vtg)], 4, 8).unwrap();
    let ade = rep.heads[0].ade.unwrap();
    assert!(ade < 0.02, "ADE {ade}");
    // The final waypoint of a synthetic trace is the place point: it lands in the goal box.
    assert_eq!(pib(&model, &batch, Expert::Vtg), 100.0);
}

#[test]
fn attention_readout_overfits_a_tiny_batch() {
    let (_d, ds) = dataset(4, 14);
    let model = model_for(&ds, 4);
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    let (first, last) = fit_all(&model, &batch, Expert::Attention, 100);
    assert!(
        last < 0.05 && last < first / 20.0,
        "attention loss {first} -> {last}"
    );
    assert_eq!(pib(&model, &batch, Expert::Attention), 100.0);
}

/// The text baseline's own LoRA (`text_lora`): a text stage that trains
/// only `lora.text` teaches the baseline its answers while the base weights,
/// and so every typed expert's encoding, stay exactly as they were; the state
/// is saved as `lora_text.safetensors` and decodes the same after a reload.
#[test]
fn text_lora_learns_answers_without_moving_the_base_weights() {
    let (_d, ds) = dataset(2, 16);
    let corpus = ds.corpus().unwrap();
    let tok = Tokenizer::build(corpus.iter().map(String::as_str), 1, 512);
    let cfg = ModelConfig {
        text_lora: true,
        ..model_config()
    };
    let model = GroundingModel::new(cfg, tok, 6, &Device::Cpu).unwrap();
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    let images: Vec<_> = batch.iter().map(|s| &s.image).collect();
    let queries = prompts(&batch, Expert::Pointing).unwrap();
    let queries: Vec<&str> = queries.iter().map(String::as_str).collect();
    let hidden = |m: &GroundingModel| {
        m.encode(&images, &queries, Expert::Pointing)
            .unwrap()
            .hidden
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    };
    let before = hidden(&model);
    let loss_of = |m: &GroundingModel| text_loss(m, &batch).unwrap().to_scalar::<f32>().unwrap();
    let first = loss_of(&model);
    fit_text(&model, &batch, &["lora.text".to_string()], 60, 2e-2);
    let last = loss_of(&model);
    assert!(
        last < first / 4.0,
        "text loss through lora.text {first} -> {last}"
    );
    assert_eq!(hidden(&model), before, "a typed expert's encoding moved");

    let dir = tempfile::tempdir().unwrap();
    model.save(dir.path()).unwrap();
    assert!(dir.path().join("lora_text.safetensors").is_file());
    let loaded = GroundingModel::load(dir.path(), &Device::Cpu).unwrap();
    assert!(loaded.backbone().has_text_lora());
    let (p, _) = pvla_training::objective::text_example(batch[0]).unwrap();
    let decode = |m: &GroundingModel| {
        m.backbone()
            .generate_uncached(&batch[0].image, &p, 24)
            .unwrap()
    };
    assert_eq!(decode(&loaded), decode(&model));
    assert_eq!(loss_of(&loaded), last);
}

#[test]
fn text_baseline_overfits_and_decodes_parseable_answers() {
    let (_d, ds) = dataset(2, 15);
    let model = model_for(&ds, 5);
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    fit_text(&model, &batch, &["backbone".to_string()], 80, 5e-3);
    let loss = text_loss(&model, &batch)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(loss < 0.05, "text loss {loss}");
    let rep = evaluate(&model, &batch, &[HeadKind::Text], 2, 32).unwrap();
    assert_eq!(rep.heads[0].parse_failure_rate, Some(0.0));
    assert_eq!(rep.heads[0].text_accuracy, Some(100.0));
    // KV-cached greedy decoding gives exactly the uncached result.
    let (p, _) = pvla_training::objective::text_example(batch[0]).unwrap();
    let bb = model.backbone();
    let cached = bb
        .generate_with(
            &batch[0].image,
            &p,
            DecodeOptions {
                max_new_tokens: 24,
                repetition_penalty: 1.0,
                min_new_tokens: 0,
            },
        )
        .unwrap();
    let uncached = bb.generate_uncached(&batch[0].image, &p, 24).unwrap();
    assert_eq!(cached, uncached);
}

#[test]
fn grpo_raises_the_in_box_rate_of_an_offset_head() {
    let (_d, ds) = dataset(4, 16);
    let model = model_for(&ds, 6);
    // Supervise the head on targets shifted right of the goal box, so it points outside it.
    let mut shifted: Vec<Sample> = ds.samples.clone();
    for s in &mut shifted {
        let b = s.record.goal_bbox;
        s.record.place_point = [(b[2] + 0.05).min(1.0), s.record.place_point[1]];
    }
    let sb: Vec<&Sample> = shifted.iter().collect();
    fit_all(&model, &sb, Expert::Pointing, 100);
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    let before = pib(&model, &batch, Expert::Pointing);
    assert_eq!(before, 0.0, "the offset head should miss every box");
    // Refine with GRPO only (no SFT term), on the true boxes, the pointing head alone.
    let reference = snapshot_pointing(&model).unwrap();
    let vars = trainable_vars(model.groups(), &["head.pointing".to_string()]);
    let mut opt = adamw(&vars, 5e-3);
    let cfg = GrpoConfig {
        samples: 16,
        lambda_sft: 0.0,
        lambda_kl: 0.0,
        ..GrpoConfig::default()
    };
    for step in 0..100u64 {
        let (loss, _) = grpo_step_loss(&model, &reference, &batch, &cfg, step).unwrap();
        optimizer_step(&mut opt, &vars, &loss, 1.0).unwrap();
    }
    let after = pib(&model, &batch, Expert::Pointing);
    assert!(
        after > before && after >= 75.0,
        "in-box rate {before}% -> {after}%"
    );
}

#[test]
fn checkpoint_round_trip_gives_identical_outputs() {
    let (_d, ds) = dataset(3, 17);
    let model = model_for(&ds, 7);
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    // Move every LoRA off zero so the round trip covers it.
    fit(
        &model,
        &batch,
        Expert::Pointing,
        &all_groups(&model),
        3,
        1e-2,
        &LossWeights::default(),
    );
    let dir = tempfile::tempdir().unwrap();
    model.save(dir.path()).unwrap();
    for f in [
        "backbone",
        "adapter",
        "head_pointing",
        "head_ofg",
        "head_vtg",
        "lora_pointing",
        "lora_ofg",
        "lora_vtg",
        "lora_attention",
    ] {
        assert!(dir.path().join(format!("{f}.safetensors")).exists(), "{f}");
    }
    let loaded = GroundingModel::load(dir.path(), &Device::Cpu).unwrap();
    for e in Expert::ALL {
        assert_eq!(
            predictions(&model, &batch, e),
            predictions(&loaded, &batch, e),
            "{e}"
        );
    }
    let (p, _) = pvla_training::objective::text_example(batch[0]).unwrap();
    assert_eq!(
        model.backbone().generate(&batch[0].image, &p, 8).unwrap(),
        loaded.backbone().generate(&batch[0].image, &p, 8).unwrap()
    );
}

#[test]
fn missing_or_misshaped_tensors_are_named() {
    let (_d, ds) = dataset(1, 18);
    let model = model_for(&ds, 8);
    let dir = tempfile::tempdir().unwrap();
    model.save(dir.path()).unwrap();
    let file = dir.path().join("head_pointing.safetensors");
    let mut tensors = candle_core::safetensors::load(&file, &Device::Cpu).unwrap();
    tensors.remove("ln.weight");
    candle_core::safetensors::save(&tensors, &file).unwrap();
    let err = model.load_part(&file).unwrap_err();
    assert!(
        matches!(
            err,
            pvla_grounding::GroundingError::Backbone(pvla_backbone::BackboneError::MissingTensor { ref tensor, .. })
                if tensor == "ln.weight"
        ),
        "{err}"
    );
    assert!(err.to_string().contains("head_pointing.safetensors"));
    tensors.insert(
        "ln.weight".into(),
        Tensor::zeros(7, candle_core::DType::F32, &Device::Cpu).unwrap(),
    );
    candle_core::safetensors::save(&tensors, &file).unwrap();
    let err = model.load_part(&file).unwrap_err().to_string();
    assert!(
        err.contains("`ln.weight` has shape [7], the model expects [32]"),
        "{err}"
    );
    tensors.insert(
        "ln.weight".into(),
        Tensor::zeros(32, candle_core::DType::F32, &Device::Cpu).unwrap(),
    );
    tensors.insert(
        "extra.bias".into(),
        Tensor::zeros(2, candle_core::DType::F32, &Device::Cpu).unwrap(),
    );
    candle_core::safetensors::save(&tensors, &file).unwrap();
    let err = model.load_part(&file).unwrap_err().to_string();
    assert!(
        err.contains("`extra.bias` is not part of the model"),
        "{err}"
    );
}

#[test]
fn wrong_image_size_and_non_finite_states_are_errors() {
    let (_d, ds) = dataset(1, 19);
    let model = model_for(&ds, 9);
    let small = image::RgbImage::new(W - 8, H);
    let err = model
        .backbone()
        .encode(&small, "put carrot on plate", None)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("image is 56x48 but the backbone `embedded` expects 64x48"),
        "{err}"
    );
    // Poison the final norm: H_mm becomes NaN and encoding refuses to hand it on.
    let data = model.groups()["backbone"].data().lock().unwrap();
    let w = data.get("norm.weight").unwrap();
    w.set(&Tensor::full(f32::NAN, 32, &Device::Cpu).unwrap())
        .unwrap();
    drop(data);
    let err = model
        .backbone()
        .encode(
            &ds.samples[0].image,
            "put carrot on plate",
            Some(Expert::Pointing),
        )
        .unwrap_err();
    assert!(
        matches!(err, pvla_backbone::BackboneError::NonFinite { .. }),
        "{err}"
    );
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    let images: Vec<_> = batch.iter().map(|s| &s.image).collect();
    assert!(
        model
            .predict(&images, &["put carrot on plate"], Expert::Pointing)
            .is_err()
    );
}

#[test]
fn same_seed_same_model_and_lora_switches_outputs() {
    let (_d, ds) = dataset(2, 20);
    let a = model_for(&ds, 42);
    let b = model_for(&ds, 42);
    let c = model_for(&ds, 43);
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    assert_eq!(
        predictions(&a, &batch, Expert::Pointing),
        predictions(&b, &batch, Expert::Pointing)
    );
    assert_ne!(
        predictions(&a, &batch, Expert::Pointing),
        predictions(&c, &batch, Expert::Pointing)
    );
    // Train only the Pointing LoRA: the OFG expert's encoding is untouched, the Pointing one changes.
    let img = &ds.samples[0].image;
    let enc = |e| {
        a.backbone()
            .encode(img, "q", Some(e))
            .unwrap()
            .hidden
            .to_vec2::<f32>()
            .unwrap()
    };
    let (before_pt, before_ofg) = (enc(Expert::Pointing), enc(Expert::Ofg));
    fit(
        &a,
        &batch,
        Expert::Pointing,
        &["lora.pointing".to_string()],
        3,
        1e-2,
        &LossWeights::default(),
    );
    assert_ne!(before_pt, enc(Expert::Pointing));
    assert_eq!(before_ofg, enc(Expert::Ofg));
}

#[test]
fn point_scores_are_reported_per_task_and_per_target_size() {
    let (_d, ds) = dataset(24, 41);
    let model = model_for(&ds, 5);
    let batch: Vec<&Sample> = ds.samples.iter().collect();
    let rep = evaluate(&model, &batch, &[HeadKind::Typed(Expert::Pointing)], 8, 8).unwrap();
    let r = &rep.heads[0];
    let tasks: std::collections::BTreeSet<&str> =
        ds.samples.iter().map(|s| s.record.task.as_str()).collect();
    assert_eq!(
        r.by_task
            .keys()
            .map(String::as_str)
            .collect::<std::collections::BTreeSet<_>>(),
        tasks
    );
    for groups in [
        r.by_task.values().copied().collect::<Vec<_>>(),
        r.by_size.values().copied().collect(),
    ] {
        assert_eq!(groups.iter().map(|g| g.samples).sum::<usize>(), r.samples);
        // The overall rate is the sample-weighted mean of the groups'.
        let weighted: f64 =
            groups.iter().map(|g| g.pib * g.samples as f64).sum::<f64>() / r.samples as f64;
        assert!(
            (weighted - r.pib.unwrap()).abs() < 1e-9,
            "{weighted} vs {:?}",
            r.pib
        );
    }
    let printed = rep.to_string();
    assert!(
        printed.contains("pointing by task and target size"),
        "{printed}"
    );
    for task in tasks {
        assert!(printed.contains(task), "{task} missing from\n{printed}");
    }
}
