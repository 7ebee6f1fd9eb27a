//! The Qwen2.5-VL backbone against the Hugging Face reference.
//!
//! The fixtures under `tests/fixtures/qwen2_5_vl/` were written by
//! `tools/qwen_fixture/make_fixture.py` (transformers 5.27.1, torch 2.15.0):
//! two tiny random models (sharded f32 with transformers 5.x names; single
//! bf16 file with the original names and flat config) and, per case, a
//! generated image, the prompt and what the reference computed;
//! `tools/qwen_fixture/make_nora15_fixture.py` wrote `model_nora15` (a
//! NORA-1.5 `VLAWithExpert` layout: the VLM under `vlm.`, its vocabulary
//! extended by 2048 FAST action tokens, an action expert beside it) and
//! `case_nora15`.
#![allow(clippy::unwrap_used)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use pvla_backbone::BackboneError;
use pvla_backbone::lora::LoraConfig;
use pvla_backbone::qwen2_5_vl::{Qwen25Vl, Qwen25VlOptions, open_qwen2_5_vl, preprocess};
use pvla_backbone::{Backbone, Expert, TextGenerator};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/qwen2_5_vl")
}

struct Case {
    model: Qwen25Vl,
    image: image::RgbImage,
    prompt: String,
    meta: serde_json::Value,
    reference: HashMap<String, Tensor>,
}

fn case(name: &str) -> Case {
    let dir = fixtures().join(name);
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("reference.json")).unwrap())
            .unwrap();
    let model_dir = match name {
        "case_small" => "model_sharded",
        "case_nora15" => "model_nora15",
        _ => "model_single",
    };
    let model = open_qwen2_5_vl(&fixtures().join(model_dir), Qwen25VlOptions::default()).unwrap();
    Case {
        model,
        image: image::open(dir.join("image.png")).unwrap().to_rgb8(),
        prompt: meta["prompt"].as_str().unwrap().to_string(),
        reference: candle_core::safetensors::load(dir.join("reference.safetensors"), &Device::Cpu)
            .unwrap(),
        meta,
    }
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims(), "shapes differ");
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

fn ids(t: &Tensor) -> Vec<i64> {
    t.flatten_all().unwrap().to_vec1::<i64>().unwrap()
}

fn check_preprocessing(name: &str) {
    let c = case(name);
    let pv = preprocess::preprocess(&c.image, c.model.preprocessor()).unwrap();
    let grid: Vec<i64> = pv.grid_thw.iter().map(|&g| g as i64).collect();
    assert_eq!(
        grid,
        ids(&c.reference["image_grid_thw"]),
        "{name}: grid_thw"
    );
    let shape = (pv.patches(), pv.patch_dim);
    let got = Tensor::from_vec(pv.values, shape, &Device::Cpu).unwrap();
    let d = max_abs_diff(&got, &c.reference["pixel_values"]);
    eprintln!("{name}: pixel values max |diff| {d:e}");
    assert!(d <= 1e-6, "{name}: pixel values differ by {d}");
}

#[test]
fn preprocessing_matches_the_reference_upscaled_image() {
    check_preprocessing("case_small");
}

#[test]
fn preprocessing_matches_the_reference_downscaled_image() {
    check_preprocessing("case_large");
}

fn check_forward(name: &str) {
    let c = case(name);
    let input = c.model.prepare(&c.image, &c.prompt).unwrap();
    let got_ids: Vec<i64> = input.tokens.ids.iter().map(|&t| i64::from(t)).collect();
    assert_eq!(got_ids, ids(&c.reference["input_ids"]), "{name}: input ids");
    let vis = c.model.vision_features(&input.pixel_values).unwrap();
    let d = max_abs_diff(&vis, &c.reference["vision_output"]);
    eprintln!("{name}: vision output max |diff| {d:e}");
    assert!(d <= 1e-4, "{name}: vision output differs by {d}");
    let layers = c.model.config().text.num_hidden_layers;
    for (layer, key) in [
        (0, "hidden_states_0"),
        (1, "hidden_states_1"),
        (layers, "hidden_states_last"),
    ] {
        let (h, _, _) = c.model.forward(&input, layer, None).unwrap();
        let d = max_abs_diff(&h, &c.reference[key]);
        eprintln!("{name}: {key} max |diff| {d:e}");
        assert!(d <= 1e-4, "{name}: {key} differs by {d}");
    }
    let logits = c.model.logits(&input).unwrap();
    let d = max_abs_diff(&logits, &c.reference["logits"]);
    eprintln!("{name}: logits max |diff| {d:e}");
    assert!(d <= 1e-4, "{name}: logits differ by {d}");
}

#[test]
fn ids_vision_hidden_states_and_logits_match_the_reference_sharded_f32() {
    check_forward("case_small");
}

#[test]
fn ids_vision_hidden_states_and_logits_match_the_reference_single_bf16_windows() {
    check_forward("case_large");
}

fn check_generation(name: &str) {
    let c = case(name);
    for (penalty, key) in [
        (1.0, "generated_ids_penalty_1_0"),
        (1.05, "generated_ids_penalty_1_05"),
    ] {
        let want: Vec<u32> = c.meta[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u32)
            .collect();
        let got = c
            .model
            .generate_ids(&c.image, &c.prompt, 16, penalty)
            .unwrap();
        assert_eq!(got, want, "{name}: greedy tokens with penalty {penalty}");
    }
    // The trait decodes with Embodied-R1's penalty (1.05) and drops special tokens.
    let g = c.model.generate(&c.image, &c.prompt, 16).unwrap();
    assert_eq!(
        g.text,
        c.meta["generated_text_penalty_1_05"].as_str().unwrap()
    );
}

#[test]
fn greedy_generation_with_kv_cache_matches_the_reference_small() {
    check_generation("case_small");
}

#[test]
fn greedy_generation_with_kv_cache_matches_the_reference_large() {
    check_generation("case_large");
}

#[test]
fn nora15_vlm_matches_the_reference_and_decodes_action_tokens() {
    check_forward("case_nora15");
    // The random model's greedy answer is made of FAST action tokens.
    check_generation("case_nora15");
    let c = case("case_nora15");
    let g = c.model.generate(&c.image, &c.prompt, 4).unwrap();
    assert!(g.text.contains("<robot_action_"), "{}", g.text);
}

#[test]
fn nora15_notes_name_the_action_tokens_and_the_expert_left_unloaded() {
    let model =
        open_qwen2_5_vl(&fixtures().join("model_nora15"), Qwen25VlOptions::default()).unwrap();
    let notes = model.checkpoint_notes().join("\n");
    // 434 = the tiny tokenizer's 412 BPE tokens + Qwen's 22 special tokens.
    assert!(
        notes.contains("FAST action tokens <robot_action_0..2047> at ids 434..2481"),
        "{notes}"
    );
    for module in [
        "action_expert.* (",
        "action_in_proj.* (2)",
        "action_out_proj.* (2)",
        "action_time_mlp_in.* (2)",
        "action_time_mlp_out.* (2)",
    ] {
        assert!(notes.contains(module), "{module} in {notes}");
    }
    let unloaded = notes.lines().find(|l| l.starts_with("not loaded")).unwrap();
    assert!(!unloaded.contains("vlm"), "the VLM is loaded: {unloaded}");
    // A plain Qwen2.5-VL checkpoint has nothing to say.
    let plain =
        open_qwen2_5_vl(&fixtures().join("model_single"), Qwen25VlOptions::default()).unwrap();
    assert!(
        plain.checkpoint_notes().is_empty(),
        "{:?}",
        plain.checkpoint_notes()
    );
}

#[test]
fn nora15_missing_vlm_files_are_named_with_where_to_get_them() {
    for (file, expect, source) in [
        (
            "vlm/config.json",
            "vlm/config.json is missing",
            "declare-lab/nora-long config.json",
        ),
        (
            "vlm/tokenizer.json",
            "vlm/tokenizer.json is missing",
            "declare-lab/nora tokenizer.json",
        ),
        (
            "model.safetensors",
            "model.safetensors.index.json (sharded weights) or model.safetensors is missing",
            "huggingface-cli download declare-lab/nora-1.5 --local-dir",
        ),
    ] {
        let tmp = copy_model("model_nora15");
        std::fs::remove_file(tmp.path().join(file)).unwrap();
        let e = open_err(tmp.path()).to_string();
        assert!(e.contains(expect), "{e}");
        assert!(e.contains(source), "{e}");
    }
}

#[test]
fn nora15_without_action_tokens_or_extended_embeddings_is_refused() {
    // The tokenizer of the plain fixture: same special tokens, no FAST tokens.
    let tmp = copy_model("model_nora15");
    std::fs::copy(
        fixtures().join("model_single/tokenizer.json"),
        tmp.path().join("vlm/tokenizer.json"),
    )
    .unwrap();
    let e = open_err(tmp.path()).to_string();
    assert!(e.contains("vlm/tokenizer.json"), "{e}");
    assert!(e.contains("has no <robot_action_0>"), "{e}");
    // A config whose vocabulary stops before the action tokens.
    let tmp = copy_model("model_nora15");
    let path = tmp.path().join("vlm/config.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    v["vocab_size"] = serde_json::json!(448);
    std::fs::write(&path, v.to_string()).unwrap();
    let e = open_err(tmp.path()).to_string();
    assert!(
        e.contains("end at id 2481 but the model's vocab_size is 448"),
        "{e}"
    );
}

#[test]
fn encode_returns_h_mm_and_the_merged_patch_grid() {
    let c = case("case_large");
    let out = c.model.encode(&c.image, &c.prompt, None).unwrap();
    let ref_ids = ids(&c.reference["input_ids"]);
    assert_eq!(out.hidden.dims(), &[ref_ids.len(), 64]);
    let d = max_abs_diff(&out.hidden, &c.reference["hidden_states_last"]);
    assert!(d <= 1e-4, "H_mm differs by {d}");
    // 168x252 pixels -> 12x18 patches -> 6x9 merged tokens of width 64.
    assert_eq!(out.visual_features.dims(), &[64, 6, 9]);
    let image_pad = c.model.config().image_token_id as i64;
    assert!(out.visual_range.clone().all(|i| ref_ids[i] == image_pad));
    assert_eq!(out.visual_range.len(), 54);
    // F_vis[:, r, c] is the merged token r * 9 + c.
    let vis = &c.reference["vision_output"];
    let token = vis.get(2 * 9 + 5).unwrap();
    let column = out
        .visual_features
        .narrow(1, 2, 1)
        .unwrap()
        .narrow(2, 5, 1)
        .unwrap()
        .flatten_all()
        .unwrap();
    assert!(max_abs_diff(&column, &token) <= 1e-4);
    // The prompt range decodes back to the prompt.
    let prompt_ids: Vec<u32> = out.text_range.clone().map(|i| ref_ids[i] as u32).collect();
    assert_eq!(c.model.tokenizer().decode(&prompt_ids).unwrap(), c.prompt);

    // A configurable layer: hidden_states[1].
    let mut model = c.model.clone();
    model.set_hidden_layer(1).unwrap();
    let out1 = model.encode(&c.image, &c.prompt, None).unwrap();
    assert!(max_abs_diff(&out1.hidden, &c.reference["hidden_states_1"]) <= 1e-4);
    let err = model.set_hidden_layer(3).unwrap_err().to_string();
    assert!(err.contains("hidden_layer = 3"), "{err}");
    let err = model
        .encode(&c.image, "look <|vision_start|> here", None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("special token <|vision_start|>"), "{err}");
}

#[test]
fn image_sizing_can_be_overridden_as_embodied_r1_evaluates() {
    let dir = fixtures().join("model_sharded");
    let image = image::RgbImage::from_pixel(640, 480, image::Rgb([90, 120, 30]));
    // Embodied-R1's evaluation sizing: a 640x480 camera image stays 644x476.
    let model = open_qwen2_5_vl(
        &dir,
        Qwen25VlOptions {
            min_pixels: Some(256 * 28 * 28),
            max_pixels: Some(1605632),
            ..Qwen25VlOptions::default()
        },
    )
    .unwrap();
    let input = model.prepare(&image, "put carrot on plate").unwrap();
    assert_eq!(input.pixel_values.grid_thw, [1, 34, 46]);
    assert_eq!(input.tokens.image_range.len(), 17 * 23);
    let err = open_qwen2_5_vl(
        &dir,
        Qwen25VlOptions {
            min_pixels: Some(10_000),
            max_pixels: Some(5_000),
            ..Qwen25VlOptions::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("min_pixels = 10000 exceeds max_pixels = 5000"),
        "{err}"
    );
}

#[test]
fn lora_on_attention_changes_hidden_states_only_when_non_zero() {
    let c = case("case_small");
    let mut model = c.model.clone();
    let cfg = LoraConfig {
        rank: 2,
        alpha: 4.0,
    };
    let zero_map = VarMap::new();
    model
        .attach_lora(
            Expert::Pointing,
            &cfg,
            VarBuilder::from_varmap(&zero_map, DType::F32, &Device::Cpu),
        )
        .unwrap();
    let trained_map = VarMap::new();
    model
        .attach_lora(
            Expert::Ofg,
            &cfg,
            VarBuilder::from_varmap(&trained_map, DType::F32, &Device::Cpu),
        )
        .unwrap();
    // PEFT names, GQA shapes: k/v project to 2 heads x 16.
    {
        let data = trained_map.data().lock().unwrap();
        assert_eq!(
            data["layers.0.self_attn.k_proj.lora_B.weight"].dims(),
            &[32, 2]
        );
        assert_eq!(
            data["layers.1.self_attn.o_proj.lora_A.weight"].dims(),
            &[2, 64]
        );
        for (name, var) in data.iter() {
            if name.contains("lora_B") {
                let t = Tensor::randn(0f32, 0.5, var.dims(), &Device::Cpu).unwrap();
                var.set(&t).unwrap();
            }
        }
    }
    let base = model.encode(&c.image, &c.prompt, None).unwrap().hidden;
    let zero = model
        .encode(&c.image, &c.prompt, Some(Expert::Pointing))
        .unwrap()
        .hidden;
    let trained = model
        .encode(&c.image, &c.prompt, Some(Expert::Ofg))
        .unwrap()
        .hidden;
    assert!(max_abs_diff(&base, &zero) <= 1e-6);
    assert!(max_abs_diff(&base, &trained) > 1e-2);
    let err = model
        .encode(&c.image, &c.prompt, Some(Expert::Vtg))
        .unwrap_err()
        .to_string();
    assert!(err.contains("no LoRA state for expert `vtg`"), "{err}");
}

/// A copy of a fixture model (with its subdirectories) in a temporary
/// directory, to break.
fn copy_model(name: &str) -> tempfile::TempDir {
    fn copy_dir(from: &Path, to: &Path) {
        for entry in std::fs::read_dir(from).unwrap() {
            let p = entry.unwrap().path();
            let target = to.join(p.file_name().unwrap());
            if p.is_dir() {
                std::fs::create_dir(&target).unwrap();
                copy_dir(&p, &target);
            } else {
                std::fs::copy(&p, target).unwrap();
            }
        }
    }
    let tmp = tempfile::tempdir().unwrap();
    copy_dir(&fixtures().join(name), tmp.path());
    tmp
}

fn open_err(dir: &Path) -> BackboneError {
    open_qwen2_5_vl(dir, Qwen25VlOptions::default()).unwrap_err()
}

#[test]
fn a_tensor_missing_from_the_index_is_named_with_the_file() {
    let tmp = copy_model("model_sharded");
    let index = tmp.path().join("model.safetensors.index.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&index).unwrap()).unwrap();
    let name = "model.visual.blocks.2.attn.qkv.bias";
    assert!(
        v["weight_map"]
            .as_object_mut()
            .unwrap()
            .remove(name)
            .is_some()
    );
    std::fs::write(&index, v.to_string()).unwrap();
    match open_err(tmp.path()) {
        BackboneError::MissingTensor { file, tensor } => {
            assert_eq!(tensor, name);
            assert_eq!(file, index);
        }
        e => panic!("unexpected error {e}"),
    }
}

#[test]
fn a_tensor_of_the_wrong_shape_is_named_with_its_file() {
    let tmp = copy_model("model_single");
    let file = tmp.path().join("model.safetensors");
    let mut tensors = candle_core::safetensors::load(&file, &Device::Cpu).unwrap();
    let name = "model.layers.1.self_attn.k_proj.weight";
    assert_eq!(tensors[name].dims(), &[32, 64]);
    let wrong = tensors[name].reshape((64, 32)).unwrap();
    tensors.insert(name.to_string(), wrong);
    candle_core::safetensors::save(&tensors, &file).unwrap();
    let err = open_err(tmp.path());
    let msg = err.to_string();
    match err {
        BackboneError::TensorShape {
            file: f,
            tensor,
            got,
            expected,
        } => {
            assert_eq!((f, tensor.as_str()), (file, name));
            assert_eq!((got, expected), (vec![64, 32], vec![32, 64]));
        }
        e => panic!("unexpected error {e}"),
    }
    assert!(
        msg.contains(name) && msg.contains("model.safetensors"),
        "{msg}"
    );
}

fn with_config_edit(model: &str, edit: impl FnOnce(&mut serde_json::Value)) -> String {
    let tmp = copy_model(model);
    let path = tmp.path().join("config.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&path, v.to_string()).unwrap();
    open_err(tmp.path()).to_string()
}

#[test]
fn unsupported_config_fields_are_errors_naming_the_field() {
    let e = with_config_edit("model_single", |v| v["hidden_act"] = "gelu".into());
    assert!(e.contains("`hidden_act`") && e.contains("gelu"), "{e}");
    let e = with_config_edit("model_single", |v| {
        v["rope_scaling"]["type"] = "yarn".into();
    });
    assert!(
        e.contains("`rope_scaling.type`") && e.contains("yarn"),
        "{e}"
    );
    let e = with_config_edit("model_sharded", |v| {
        v["text_config"]["rope_parameters"]["rope_type"] = "linear".into();
    });
    assert!(
        e.contains("`text_config.rope_parameters.rope_type`") && e.contains("linear"),
        "{e}"
    );
    let e = with_config_edit("model_sharded", |v| {
        v["vision_config"]["hidden_act"] = "quick_gelu".into();
    });
    assert!(e.contains("`vision_config.hidden_act`"), "{e}");
    let e = with_config_edit("model_single", |v| v["use_sliding_window"] = true.into());
    assert!(e.contains("`use_sliding_window`"), "{e}");
    let e = with_config_edit("model_single", |v| v["attention_sinks"] = 4.into());
    assert!(
        e.contains("`attention_sinks`") && e.contains("not supported"),
        "{e}"
    );
    let e = with_config_edit("model_single", |v| {
        v["rope_scaling"]["mrope_section"] = serde_json::json!([2, 3, 4]);
    });
    assert!(
        e.contains("`mrope_section`") && e.contains("[2, 3, 4]"),
        "{e}"
    );
}

#[test]
fn generic_transformers_fields_are_accepted_and_quantization_is_not() {
    // Some transformers versions write every generic config attribute into
    // vision_config, and 4.52+ repeat the text fields beside text_config.
    let tmp = copy_model("model_single");
    let path = tmp.path().join("config.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    for (k, x) in [
        ("return_dict", serde_json::json!(true)),
        ("pruned_heads", serde_json::json!({})),
        ("bad_words_ids", serde_json::Value::Null),
        ("temperature", serde_json::json!(1.0)),
        (
            "_name_or_path",
            serde_json::json!("Qwen/Qwen2.5-VL-3B-Instruct"),
        ),
    ] {
        v["vision_config"][k] = x.clone();
        v[k] = x;
    }
    std::fs::write(&path, v.to_string()).unwrap();
    let model = open_qwen2_5_vl(tmp.path(), Qwen25VlOptions::default()).unwrap();
    assert_eq!(model.config().text.num_key_value_heads, 2);

    let mut nested: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixtures().join("model_sharded/config.json")).unwrap(),
    )
    .unwrap();
    nested["hidden_size"] = 64.into();
    nested["rope_theta"] = 1e6.into();
    let tmp = copy_model("model_sharded");
    std::fs::write(tmp.path().join("config.json"), nested.to_string()).unwrap();
    assert!(open_qwen2_5_vl(tmp.path(), Qwen25VlOptions::default()).is_ok());

    let e = with_config_edit("model_single", |v| {
        v["quantization_config"] = serde_json::json!({"quant_method": "awq"});
    });
    assert!(
        e.contains("`quantization_config`") && e.contains("not supported"),
        "{e}"
    );
    let e = with_config_edit("model_single", |v| {
        v["vision_config"]["pruned_heads"] = serde_json::json!({"0": [1]});
    });
    assert!(e.contains("`vision_config.pruned_heads`"), "{e}");
}

#[test]
fn missing_checkpoint_files_are_named_with_where_to_get_the_weights() {
    for (model, file, expect) in [
        ("model_sharded", "config.json", "config.json is missing"),
        (
            "model_sharded",
            "tokenizer.json",
            "tokenizer.json is missing",
        ),
        (
            "model_sharded",
            "model-00002-of-00002.safetensors",
            "model-00002-of-00002.safetensors (a shard named in model.safetensors.index.json) is missing",
        ),
        (
            "model_single",
            "model.safetensors",
            "model.safetensors.index.json (sharded weights) or model.safetensors is missing",
        ),
    ] {
        let tmp = copy_model(model);
        std::fs::remove_file(tmp.path().join(file)).unwrap();
        let e = open_err(tmp.path()).to_string();
        assert!(e.contains(expect), "{e}");
        assert!(
            e.contains("huggingface-cli download IffYuan/Embodied-R1-3B-v1 --local-dir"),
            "{e}"
        );
    }
    let e = open_err(Path::new("/nonexistent/Embodied-R1-3B")).to_string();
    assert!(e.contains("/nonexistent/Embodied-R1-3B"), "{e}");
}
