//! Generated labels are consistent with the images they describe, and a seed
//! gives the same files.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use pvla_datagen as dataset;

fn read_json_lines(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn point(v: &serde_json::Value) -> [f64; 2] {
    [v[0].as_f64().unwrap(), v[1].as_f64().unwrap()]
}

fn inside(p: [f64; 2], b: &serde_json::Value, tol: f64) -> bool {
    let b: Vec<f64> = b
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    p[0] >= b[0] - tol && p[0] <= b[2] + tol && p[1] >= b[1] - tol && p[1] <= b[3] + tol
}

#[test]
fn labels_match_images_and_seed_is_deterministic() {
    let (w, h) = (160u32, 120u32);
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    // Determinism for a seed holds whatever the number of workers.
    dataset::generate(a.path(), 4, 11, (w, h), Default::default(), 1, |_| {}).unwrap();
    dataset::generate(b.path(), 4, 11, (w, h), Default::default(), 2, |_| {}).unwrap();

    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.path().join("manifest.json")).unwrap())
            .unwrap();
    assert_eq!(manifest["schema_version"], 1);
    assert_eq!(manifest["n"], 4);
    assert_eq!(manifest["camera"]["width"], w);

    let samples = read_json_lines(&a.path().join("samples.jsonl"));
    assert_eq!(samples.len(), 4);
    let tasks: std::collections::BTreeSet<_> = samples
        .iter()
        .map(|s| s["task"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(tasks.len(), 4, "every task appears: {tasks:?}");
    let px = 1.0 / f64::from(w - 1);
    for s in &samples {
        let mask = |key: &str| {
            image::open(a.path().join(s[key].as_str().unwrap()))
                .unwrap()
                .into_luma8()
        };
        let (source, part, goal) = (mask("source_mask"), mask("part_mask"), mask("goal_mask"));
        for (name, m) in [("source", &source), ("part", &part), ("goal", &goal)] {
            assert!(
                m.pixels().any(|p| p.0[0] == 255),
                "sample {}: empty {name} mask",
                s["id"]
            );
        }
        // The pick point lies on the functional part.
        let pick = point(&s["pick_point"]);
        let (u, v) = (
            (pick[0] * f64::from(w - 1)).round() as u32,
            (pick[1] * f64::from(h - 1)).round() as u32,
        );
        assert_eq!(
            part.get_pixel(u, v).0[0],
            255,
            "sample {}: pick {pick:?} off the part mask",
            s["id"]
        );
        // The part is inside the source.
        assert_eq!(source.get_pixel(u, v).0[0], 255);
        // The trace starts on the source and ends in the goal region.
        let trace: Vec<[f64; 2]> = s["trace"].as_array().unwrap().iter().map(point).collect();
        assert_eq!(trace.len(), 8);
        assert!(
            inside(trace[0], &s["source_bbox"], 2.0 * px),
            "sample {}: trace starts at {:?}",
            s["id"],
            trace[0]
        );
        assert!(
            inside(trace[7], &s["goal_bbox"], 2.0 * px),
            "sample {}: trace ends at {:?}",
            s["id"],
            trace[7]
        );
        assert!(inside(point(&s["place_point"]), &s["goal_bbox"], 2.0 * px));
        // Depth is 16-bit millimetres with valid readings on the table.
        let depth = image::open(a.path().join(s["depth"].as_str().unwrap()))
            .unwrap()
            .into_luma16();
        let centre = depth.get_pixel(w / 2, h / 2).0[0];
        assert!((200..2000).contains(&centre), "centre depth {centre} mm");
    }

    // Same seed, same bytes.
    for entry in [
        "samples.jsonl",
        "rgb/000002.png",
        "depth/000003.png",
        "masks/000001_part.png",
    ] {
        assert_eq!(
            std::fs::read(a.path().join(entry)).unwrap(),
            std::fs::read(b.path().join(entry)).unwrap(),
            "{entry} differs between two runs with the same seed"
        );
    }
}

/// Instructed and reworded samples: a named source and goal among other
/// sources and receptacles (each recorded with its role), pairs that cross
/// the SimplerEnv tasks, labels on the named objects, and instructions whose
/// phrases name source and goal uniquely in the scene.
#[test]
fn instructed_reworded_samples_name_the_pair_among_candidates() {
    use pvla_widowx_sim::tasks::{self, SuiteTask, Task};
    let dir = tempfile::tempdir().unwrap();
    let mix = dataset::SceneMix {
        instructed: 1.0,
        reworded: 0.5,
    };
    dataset::generate(dir.path(), 8, 5, (160, 120), mix, 2, |_| {}).unwrap();
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("manifest.json")).unwrap())
            .unwrap();
    assert_eq!(manifest["scene_mix"]["instructed"], 1.0);
    let samples = read_json_lines(&dir.path().join("samples.jsonl"));
    let simpler_pairs: Vec<(String, String)> = Task::ALL
        .iter()
        .map(|t| {
            let a = t.assignment();
            let d = |k| pvla_widowx_sim::objects::ObjectModel::of(k).description;
            (d(a.source), d(a.goal))
        })
        .collect();
    let (mut reworded, mut crossed) = (0, 0);
    for s in &samples {
        let (source, goal) = (s["source"].as_str().unwrap(), s["goal"].as_str().unwrap());
        let instruction = s["instruction"].as_str().unwrap();
        assert!(
            instruction.contains(source) && instruction.contains(goal),
            "{instruction:?} names {source:?} and {goal:?}"
        );
        // The labels sit on the named objects.
        assert!(
            inside(point(&s["pick_point"]), &s["source_bbox"], 0.01),
            "{s}"
        );
        assert!(
            inside(point(&s["place_point"]), &s["goal_bbox"], 0.02),
            "{s}"
        );
        let distractors = s["distractors"].as_array().unwrap();
        let roles: Vec<&str> = distractors
            .iter()
            .filter_map(|d| d["role"].as_str())
            .collect();
        // Instructed scenes hold one other receptacle and one or two other sources.
        assert_eq!(roles.iter().filter(|r| **r == "goal").count(), 1, "{s}");
        assert!(
            (1..=2).contains(&roles.iter().filter(|r| **r == "source").count()),
            "{s}"
        );
        for d in distractors {
            let other = d["description"].as_str().unwrap();
            assert!(
                other != source && other != goal,
                "{other} is the pair's name"
            );
        }
        let task = SuiteTask::from_key(s["task"].as_str().unwrap()).unwrap();
        let plain: Vec<String> = tasks::goals_for(task.task.source())
            .into_iter()
            .map(|g| tasks::instructed(task.task.source(), g).instruction)
            .collect();
        reworded += usize::from(!plain.iter().any(|p| p == instruction));
        crossed += usize::from(
            plain.iter().any(|p| p == instruction)
                && !simpler_pairs.contains(&(source.to_string(), goal.to_string())),
        );
    }
    assert!(reworded >= 2, "only {reworded} of 8 instructions reworded");
    assert!(crossed >= 1, "no sample names a pair across the tasks");
}
