//! A backbone added from outside the workspace's crates: one module with a
//! `ReadoutModel` and one `inventory::submit!`, and a pipeline can name it.
//! Nothing in the runner, the contracts or `pvla check` changes for it.
//!
//! The new kind, `tiny_fixture`, reads the tiny Qwen2.5-VL reference model of
//! `pvla-backbone`'s fixtures at the observation's own size (no resize), a
//! different text frame than the built-in `qwen2_5_vl` kind's.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use candle_core::Device;
use pvla_backbone::Expert;
use pvla_backbone::qwen2_5_vl::{Qwen25Vl, Qwen25VlOptions, open_qwen2_5_vl};
use pvla_contracts::{Pipeline, RgbImage};
use pvla_grounding::model::Prediction;
use pvla_grounding::readout::{
    self, BackboneInfo, CheckpointPaths, ReadoutModel, RegisteredBackbone, TypedHeadsInfo,
};
use pvla_grounding::{GroundingError, Result};
use pvla_runner::{Perception, RunnerError};

/// The new backbone's module: its model, what it reports, its registration.
mod tiny_fixture {
    use super::*;

    pub struct TinyFixture(pub Qwen25Vl);

    impl ReadoutModel for TinyFixture {
        fn info(&self, width: u32, height: u32) -> Result<BackboneInfo> {
            Ok(BackboneInfo {
                hidden_size: self.0.config().text.hidden_size,
                visual_grid: (height as usize / 28, width as usize / 28),
                text_frame: (width, height),
                notes: Vec::new(),
            })
        }

        fn typed(&self, _: u32, _: u32) -> Result<Option<TypedHeadsInfo>> {
            Ok(None)
        }

        fn read_typed(
            &self,
            _: &RgbImage,
            _: &str,
            expert: Expert,
            _: Option<Expert>,
        ) -> Result<Prediction> {
            Err(GroundingError::Unsupported(format!(
                "tiny_fixture has no `{expert}` head"
            )))
        }

        fn generate(
            &self,
            image: &RgbImage,
            prompt: &str,
            max_new_tokens: usize,
        ) -> Result<String> {
            use pvla_backbone::TextGenerator;
            let image =
                image::RgbImage::from_raw(image.width, image.height, image.data.clone()).unwrap();
            Ok(self.0.generate(&image, prompt, max_new_tokens)?.text)
        }
    }

    fn locate(paths: &CheckpointPaths) -> Result<()> {
        pvla_backbone::qwen2_5_vl::CheckpointFiles::locate(paths.checkpoint)?;
        Ok(())
    }

    fn open(paths: &CheckpointPaths, device: &Device) -> Result<Box<dyn ReadoutModel>> {
        let options = Qwen25VlOptions {
            device: device.clone(),
            ..Qwen25VlOptions::default()
        };
        Ok(Box::new(TinyFixture(open_qwen2_5_vl(
            paths.checkpoint,
            options,
        )?)))
    }

    inventory::submit!(RegisteredBackbone {
        kind: "tiny_fixture",
        summary: "the tiny Qwen2.5-VL reference model of the backbone tests",
        locate,
        open,
    });
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `embodied_r1_text.toml` (text heads on Qwen2.5-VL) with its backbone
/// replaced by `[backbone]`.
fn pipeline(
    dir: &Path,
    backbone: &str,
) -> std::result::Result<Pipeline, pvla_contracts::ContractsError> {
    let file = dir.join("pipeline.toml");
    let base = root()
        .join("examples/embodied_r1_text.toml")
        .canonicalize()
        .unwrap();
    std::fs::write(
        &file,
        format!(
            "extends = {:?}\n\n[backbone]\n{backbone}\n\n[heads.pick]\nkind = \"text\"\noutput = \"point\"\nmax_new_tokens = 8\n",
            base.display().to_string()
        ),
    )
    .unwrap();
    Pipeline::load(&file)
}

fn fixture_checkpoint() -> String {
    let dir = root().join("crates/backbone/tests/fixtures/qwen2_5_vl/model_single");
    format!(
        "checkpoint = {:?}",
        dir.canonicalize().unwrap().display().to_string()
    )
}

#[test]
fn a_backbone_registered_from_a_test_is_a_kind_a_pipeline_can_name() {
    assert!(
        readout::kinds().contains(&"tiny_fixture"),
        "{:?}",
        readout::kinds()
    );
    let dir = tempfile::tempdir().unwrap();
    let p = pipeline(
        dir.path(),
        &format!("kind = \"tiny_fixture\"\n{}", fixture_checkpoint()),
    )
    .unwrap();
    let perception = Perception::open(&p).unwrap();
    let slot = &p.contract.slots[0];
    let image = RgbImage {
        width: 112,
        height: 84,
        data: vec![90; 112 * 84 * 3],
    };
    let reading = perception
        .read(slot, &image, "put the carrot on the plate")
        .unwrap();
    // A random tiny model writes tokens, not a point: the reading says so.
    let text = reading.text.expect("a text head keeps its answer");
    assert!(
        reading.point.is_some() || reading.failure.is_some(),
        "{text:?}"
    );
}

#[test]
fn an_unknown_backbone_kind_lists_the_registered_ones_at_its_key() {
    let dir = tempfile::tempdir().unwrap();
    let p = pipeline(
        dir.path(),
        &format!("kind = \"llava\"\n{}", fixture_checkpoint()),
    )
    .unwrap();
    let Err(err) = Perception::open(&p) else {
        panic!("an unknown kind opened")
    };
    let RunnerError::Pipeline(e) = &err else {
        panic!("not a located error: {err}")
    };
    let message = format!("{e:?}");
    for needle in [
        "unknown kind `llava` in [backbone]",
        "embedded",
        "qwen2_5_vl",
        "tiny_fixture",
    ] {
        assert!(message.contains(needle), "{needle} not in {message}");
    }
}

#[test]
fn a_registered_kind_names_what_its_checkpoint_lacks() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let p = pipeline(
        dir.path(),
        &format!(
            "kind = \"tiny_fixture\"\ncheckpoint = {:?}",
            empty.display().to_string()
        ),
    )
    .unwrap();
    let Err(err) = Perception::open(&p) else {
        panic!("an empty checkpoint opened")
    };
    assert!(err.to_string().contains("config.json"), "{err}");
}

/// A NORA-1.5 checkpoint is a `qwen2_5_vl` backbone: the kind reads its
/// VLM and says what it left out (what `pvla check` prints).
#[test]
fn a_nora15_checkpoint_opens_as_qwen2_5_vl_and_reports_its_action_expert() {
    let dir = tempfile::tempdir().unwrap();
    let nora = root().join("crates/backbone/tests/fixtures/qwen2_5_vl/model_nora15");
    let p = pipeline(
        dir.path(),
        &format!(
            "kind = \"qwen2_5_vl\"\ncheckpoint = {:?}",
            nora.canonicalize().unwrap().display().to_string()
        ),
    )
    .unwrap();
    let perception = Perception::open(&p).unwrap();
    let info = perception.backbone_info(112, 112).unwrap();
    assert_eq!((info.hidden_size, info.visual_grid), (64, (4, 4)));
    let notes = info.notes.join("\n");
    assert!(notes.contains("NORA-1.5 checkpoint"), "{notes}");
    assert!(notes.contains("action_expert.*"), "{notes}");
}

/// Typed heads trained on the frozen tiny Qwen2.5-VL (here: fresh heads of
/// the right shape, saved as `pvla train` saves them), named by
/// `[backbone] heads`: the pipeline's OFG and Pointing heads bind to them at
/// the camera's size and read points; heads of another checkpoint are
/// refused at `heads`.
#[test]
fn typed_heads_trained_on_a_frozen_qwen_are_read_through_backbone_heads() {
    use pvla_backbone::fingerprint::checkpoint_fingerprint;
    use pvla_grounding::adapter::AdapterConfig;
    use pvla_grounding::heads::HeadsConfig;
    use pvla_grounding::typed::{BackboneWidths, HeadsCheckpoint, TypedHeads, save_groups};

    let fixture = root()
        .join("crates/backbone/tests/fixtures/qwen2_5_vl/model_single")
        .canonicalize()
        .unwrap();
    let model = open_qwen2_5_vl(&fixture, Qwen25VlOptions::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let heads_dir = dir.path().join("heads");
    std::fs::create_dir(&heads_dir).unwrap();
    let adapter = AdapterConfig {
        dim: 32,
        queries: 8,
        heads: 1,
        ffn: 64,
        max_positions: 1024,
    };
    let heads_cfg = HeadsConfig {
        ofg_channels: 8,
        ofg_upsample: 4,
        ..HeadsConfig::default()
    };
    let experts = [Expert::Pointing, Expert::Ofg];
    let typed = TypedHeads::new(
        adapter,
        &heads_cfg,
        &experts,
        BackboneWidths {
            hidden_size: 64,
            visual_channels: 64,
        },
        4,
        &Device::Cpu,
    )
    .unwrap();
    let ckpt = HeadsCheckpoint {
        kind: "qwen2_5_vl".into(),
        checkpoint: fixture.clone(),
        fingerprint: checkpoint_fingerprint(&fixture, &model.fingerprint_settings()).unwrap(),
        adapter,
        heads: heads_cfg,
        experts: experts.to_vec(),
        phrasings: Default::default(),
    };
    ckpt.write(&heads_dir).unwrap();
    save_groups(typed.groups(), &heads_dir).unwrap();

    // The paper's contract on this backbone: OFG pick, Pointing
    // place, no LoRA (the backbone is frozen), the OFG heatmap at 4x the
    // merged grid of the 640x480 camera after the fixture's smart resize.
    let p = readout::find("qwen2_5_vl").unwrap();
    assert!(p.summary.contains("[backbone] heads"), "{}", p.summary);
    let grid = {
        use pvla_backbone::qwen2_5_vl::preprocess::smart_resize;
        let pre = model.preprocessor();
        let (h, w) = smart_resize(480, 640, pre.factor(), pre.min_pixels, pre.max_pixels).unwrap();
        (h as usize / 28, w as usize / 28)
    };
    // Its text heads are replaced whole by heads of another kind.
    let base = root()
        .join("examples/embodied_r1_text.toml")
        .canonicalize()
        .unwrap();
    let write = |heads: &Path, heatmap: (usize, usize)| {
        let file = dir.path().join("pipeline.toml");
        std::fs::write(
            &file,
            format!(
                "extends = {:?}\n\n[backbone]\nkind = \"qwen2_5_vl\"\ncheckpoint = {:?}\nheads = {:?}\n\n[heads.pick]\nkind = \"ofg\"\nheatmap = [{}, {}]\nqueries = 8\n\n[heads.place]\nkind = \"pointing\"\nqueries = 8\n",
                base.display().to_string(),
                fixture.display().to_string(),
                heads.display().to_string(),
                heatmap.0,
                heatmap.1,
            ),
        )
        .unwrap();
        Pipeline::load(&file)
    };
    let p = write(&heads_dir, (grid.0 * 4, grid.1 * 4)).unwrap();
    let perception = Perception::open(&p).unwrap();
    let image = RgbImage {
        width: 640,
        height: 480,
        data: (0..640 * 480 * 3).map(|i| (i % 251) as u8).collect(),
    };
    for slot in &p.contract.slots {
        let reading = perception
            .read(slot, &image, "put the carrot on the plate")
            .unwrap();
        let point = reading.point.expect("a typed head gives a point");
        assert!(
            (0.0..=1.0).contains(&point[0]) && (0.0..=1.0).contains(&point[1]),
            "{point:?}"
        );
    }

    // A heatmap size the decoder does not emit is refused at the head.
    let p = write(&heads_dir, (64, 64)).unwrap();
    let Err(e) = Perception::open(&p) else {
        panic!("a wrong heatmap bound")
    };
    assert!(
        e.to_string().contains("the model's OFG decoder emits"),
        "{e}"
    );

    // Heads recorded for another checkpoint are refused.
    let mut other = ckpt.clone();
    other.fingerprint = "0000000000000000".into();
    other.write(&heads_dir).unwrap();
    let p = write(&heads_dir, (grid.0 * 4, grid.1 * 4)).unwrap();
    let Err(e) = Perception::open(&p) else {
        panic!("stale heads opened")
    };
    assert!(e.to_string().contains("retrain the heads"), "{e}");

    // A heads directory without heads.json is named at `heads`.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let p = write(&empty, (grid.0 * 4, grid.1 * 4)).unwrap();
    let Err(e) = Perception::open(&p) else {
        panic!("empty heads opened")
    };
    assert!(format!("{e:?}").contains("no heads.json there"), "{e:?}");
}
