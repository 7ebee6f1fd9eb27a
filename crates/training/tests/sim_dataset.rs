//! The simulator writes a data set and training reads it: one schema
//! (`pvla_dataset`) on both sides, so what the generator labels is what the
//! heads are trained and scored on.
#![allow(clippy::unwrap_used)]

use pvla_datagen::{SceneMix, TRACE_POINTS, generate};
use pvla_grounding::metrics::point_in_mask;
use pvla_training::dataset::CandidateRole;
use pvla_training::dataset::Dataset;

#[test]
fn the_simulator_writes_what_training_reads() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (160, 120);
    let mix = SceneMix {
        instructed: 0.5,
        reworded: 0.5,
    };
    let written = generate(dir.path(), 4, 21, (w, h), mix, 2, |_| {}).unwrap();
    let data = Dataset::load(dir.path(), None, TRACE_POINTS).unwrap();
    assert_eq!(data.manifest, written);
    assert_eq!(data.manifest.scene_mix, Some(mix));
    assert_eq!(data.manifest.camera.as_ref().unwrap().width, w);
    assert_eq!(data.samples.len(), 4);
    let tasks: std::collections::BTreeSet<&str> = data
        .samples
        .iter()
        .map(|s| s.record.task.as_str())
        .collect();
    assert_eq!(tasks.len(), 4, "the generator cycles the tasks: {tasks:?}");
    for (i, s) in data.samples.iter().enumerate() {
        let r = &s.record;
        assert_eq!(r.id as usize, i, "records in id order");
        assert_eq!(s.image.dimensions(), (w, h));
        // The metrics training reports read the labels as the generator meant them.
        assert!(
            point_in_mask(r.pick_point, &s.part_mask),
            "sample {i}: pick off the part"
        );
        assert!(
            point_in_mask(r.pick_point, &s.source_mask),
            "sample {i}: part outside the source"
        );
        let inside = |p: [f32; 2], b: [f32; 4]| {
            let tol = 2.0 / (w - 1) as f32;
            p[0] >= b[0] - tol && p[0] <= b[2] + tol && p[1] >= b[1] - tol && p[1] <= b[3] + tol
        };
        assert!(
            inside(r.place_point, r.goal_bbox),
            "sample {i}: place outside the goal box"
        );
        assert!(
            inside(r.trace[0], r.source_bbox),
            "sample {i}: trace starts off the source"
        );
        assert!(
            inside(r.trace[TRACE_POINTS - 1], r.goal_bbox),
            "sample {i}: trace ends off the goal"
        );
        assert!(r.instruction.contains(' ') && !r.source.is_empty() && !r.goal.is_empty());
        for d in &r.distractors {
            assert!(d.bbox[0] <= d.bbox[2] && d.bbox[1] <= d.bbox[3]);
            assert_ne!(
                d.description, r.source,
                "sample {i}: a distractor named as the source"
            );
        }
    }
    // The mix reached the records: some samples carry candidates of the
    // other tasks (in-scene negatives), read back with their roles.
    let candidates = data
        .samples
        .iter()
        .flat_map(|s| &s.record.distractors)
        .filter(|d| d.role == Some(CandidateRole::Source))
        .count();
    assert!(
        candidates > 0,
        "no candidate sources in 4 samples at instructed = 0.5"
    );
    // Every query the trainer builds comes from the records' text.
    let corpus = data.corpus().unwrap();
    assert!(
        corpus
            .iter()
            .any(|q| q.contains(&data.samples[0].record.source))
    );
}
