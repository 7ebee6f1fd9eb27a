//! The phrasing families (`examples/phrasings/phrasings.toml`): the held-out
//! ones are the templates of the held-out pipelines, word for word; no
//! held-out phrasing is one the training queries use; and `pvla eval` with
//! a phrasings file scores the point heads once per phrasing, the paper's
//! giving the plain scores.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use pvla_grounding::model::{Phrasings, QueryTarget, SlotPhrasing};
use pvla_training::dataset::write_synthetic;
use pvla_training::eval::{EvalConfig, PhrasingSplit, load_phrasings};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `[contract.slots.<slot>] template` of a pipeline file.
fn template(pipeline: &Path, slot: &str) -> String {
    let text = std::fs::read_to_string(pipeline).unwrap();
    let doc: toml::Table = toml::from_str(&text).unwrap();
    doc["contract"]["slots"][slot]["template"]
        .as_str()
        .unwrap()
        .to_string()
}

#[test]
fn held_out_phrasings_are_the_pipelines_and_never_the_training_queries() {
    let families = load_phrasings(&root().join("examples/phrasings/phrasings.toml")).unwrap();
    let paper = families.iter().find(|f| f.name == "paper").unwrap();
    assert_eq!(paper.split, PhrasingSplit::Train);
    assert_eq!(paper.phrasing(), SlotPhrasing::paper());
    let trained = Phrasings::trained();
    let mut heldout = 0;
    for f in families
        .iter()
        .filter(|f| f.split == PhrasingSplit::Heldout)
    {
        heldout += 1;
        let dir = root().join("examples/phrasings");
        let pipeline = if dir.join(format!("{}.toml", f.name)).is_file() {
            dir.join(format!("{}.toml", f.name))
        } else {
            dir.join(format!("heldout/{}.toml", f.name))
        };
        assert_eq!(template(&pipeline, "pick"), f.pick, "{}", f.name);
        assert_eq!(template(&pipeline, "place"), f.place, "{}", f.name);
        assert!(!trained.pick.contains(&f.pick), "{} is trained on", f.name);
        assert!(
            !trained.place.contains(&f.place),
            "{} is trained on",
            f.name
        );
    }
    assert_eq!(heldout, 7);
    let query = QueryTarget::Place
        .phrased(
            &families
                .iter()
                .find(|f| f.name == "1_transfer")
                .unwrap()
                .phrasing(),
            ("put the spoon on the towel", "the spoon", "the towel"),
        )
        .unwrap();
    assert_eq!(
        query,
        "Transfer the spoon to the towel. Release it over the towel."
    );
}

#[test]
fn a_bad_phrasings_file_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("p.toml");
    let family = |name: &str, pick: &str| {
        format!(
            "[[phrasing]]\nname = \"{name}\"\nsplit = \"heldout\"\npick = \"{pick}\"\nplace = \"Place it.\"\n"
        )
    };
    std::fs::write(
        &file,
        family("a", "Grab {source}.") + &family("a", "Take {source}."),
    )
    .unwrap();
    let message = load_phrasings(&file).unwrap_err().to_string();
    assert!(message.contains("phrasing `a` is named twice"), "{message}");
    std::fs::write(&file, family("b", "Grab {sauce}.")).unwrap();
    let message = load_phrasings(&file).unwrap_err().to_string();
    assert!(
        message.contains("phrasing `b`") && message.contains("sauce"),
        "{message}"
    );
}

#[test]
fn eval_scores_the_point_heads_once_per_phrasing() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    write_synthetic(&data, 4, 128, 96, 21).unwrap();
    let config = dir.path().join("eval.toml");
    std::fs::write(
        &config,
        format!(
            "checkpoint = {:?}\ndataset = {:?}\nheads = [\"pointing\"]\nbatch_size = 4\nphrasings = {:?}\n",
            root().join("assets/bridge-model").to_str().unwrap(),
            data.to_str().unwrap(),
            root().join("examples/phrasings/phrasings.toml").to_str().unwrap()
        ),
    )
    .unwrap();
    let report = EvalConfig::load(&config)
        .unwrap()
        .run(&candle_core::Device::Cpu)
        .unwrap();
    assert_eq!(report.phrasings.len(), 8);
    let paper = &report.phrasings[0];
    assert_eq!(paper.name, "paper");
    // The same queries as the plain scores: the same figures.
    for (plain, phrased) in report.heads.iter().zip(&paper.heads) {
        assert_eq!(plain.pib, phrased.pib, "{}", plain.head);
    }
    assert!(
        report
            .phrasings
            .iter()
            .all(|p| p.heads.len() == 1 && p.heads[0].samples == 4)
    );
    let printed = report.to_string();
    assert!(
        printed.contains("by phrasing") && printed.contains("6_end_up"),
        "{printed}"
    );
}
