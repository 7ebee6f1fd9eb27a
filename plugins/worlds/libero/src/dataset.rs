//! `pvla dataset generate --world libero`: labelled grounding data from
//! LIBERO's scenes. `dataset.py` (next to this crate's manifest) draws the
//! layouts in the venv, with the world's own reset and settle, and writes
//! the files; this side starts it, then reads every record back through
//! `pvla-dataset` (the schema the trainer reads) and checks that each file a
//! record names is there, so a data set that would fail training fails here,
//! naming the file and line.

use std::path::{Path, PathBuf};
use std::process::Command;

use pvla_dataset::{Manifest, SampleRecord};

use crate::{LiberoError, Settle, venv_python};

/// The trace length the generator writes (the heads' waypoint count).
pub const WAYPOINTS: usize = 8;

/// What to generate.
#[derive(Debug, Clone)]
pub struct DatasetOptions {
    /// The data set's directory (must not exist, or be empty).
    pub out: PathBuf,
    /// Samples to write.
    pub n: u32,
    /// The layouts' seed.
    pub seed: u64,
    /// Suites whose pick-and-place scenes are drawn (empty: LIBERO-90).
    pub suites: Vec<String>,
    /// Task keys instead of whole suites (empty: every pick-and-place task).
    pub tasks: Vec<String>,
    /// `(suite, k)`: each task of the suite drawn k times as often.
    pub repeat: Vec<(String, u32)>,
    /// Square image side of the data set, pixels.
    pub size: u32,
    /// Square render side (the world's), a multiple of `size`.
    pub render: u32,
    /// Fraction of layouts that also give samples of other sources and goals.
    pub instructed: f64,
    /// Fraction of sources named by a relation though their name is unique.
    pub reworded: f64,
    /// The world's settle, as the evaluation pipeline configures it.
    pub settle: Settle,
    /// Processes drawing layouts (each its own simulator); the files do not
    /// depend on it.
    pub workers: usize,
}

/// The generator script.
pub fn dataset_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("dataset.py")
}

/// Runs the generator (its progress on stderr) and checks what it wrote;
/// returns the manifest and the records.
pub fn generate(options: &DatasetOptions) -> Result<(Manifest, Vec<SampleRecord>), LiberoError> {
    for (name, f) in [
        ("instructed", options.instructed),
        ("reworded", options.reworded),
    ] {
        if !(0.0..=1.0).contains(&f) {
            return Err(LiberoError::Dataset(format!(
                "`{name}` = {f} is not a fraction in [0, 1]"
            )));
        }
    }
    if options.size < 2 || !options.render.is_multiple_of(options.size) {
        return Err(LiberoError::Dataset(format!(
            "the render side {} must be a multiple of the image side {} (at least 2)",
            options.render, options.size
        )));
    }
    let python = venv_python()?;
    let script = dataset_script();
    let mut command = Command::new(&python);
    command
        .arg(&script)
        .arg("--out")
        .arg(&options.out)
        .args(["--n", &options.n.to_string()])
        .args(["--seed", &options.seed.to_string()])
        .args(["--size", &options.size.to_string()])
        .args(["--render", &options.render.to_string()])
        .args(["--instructed", &options.instructed.to_string()])
        .args(["--reworded", &options.reworded.to_string()])
        .args(["--workers", &options.workers.max(1).to_string()])
        .args(options.settle.args());
    if !options.suites.is_empty() {
        command.args(["--suites", &options.suites.join(",")]);
    }
    if !options.tasks.is_empty() {
        command.args(["--tasks", &options.tasks.join(",")]);
    }
    for (suite, k) in &options.repeat {
        command.args(["--repeat", &format!("{suite}={k}")]);
    }
    let status = command.status().map_err(|e| LiberoError::Spawn {
        python: python.clone(),
        script: script.clone(),
        message: e.to_string(),
    })?;
    if !status.success() {
        return Err(LiberoError::Dataset(format!(
            "`{} {}` failed ({status}); its stderr says why",
            python.display(),
            script.display()
        )));
    }
    check(&options.out)
}

/// Reads a written data set back through `pvla-dataset`: the manifest, each
/// record validated, and each file it names present.
pub fn check(dir: &Path) -> Result<(Manifest, Vec<SampleRecord>), LiberoError> {
    let manifest = Manifest::read(dir).map_err(|e| LiberoError::Dataset(e.to_string()))?;
    let records = pvla_dataset::read_records(dir, None, WAYPOINTS)
        .map_err(|e| LiberoError::Dataset(e.to_string()))?;
    if records.len() != manifest.n {
        return Err(LiberoError::Dataset(format!(
            "{}: the manifest says {} samples, samples.jsonl has {}",
            dir.display(),
            manifest.n,
            records.len()
        )));
    }
    for (line, record) in &records {
        for file in [
            &record.rgb,
            &record.depth,
            &record.source_mask,
            &record.part_mask,
            &record.goal_mask,
        ] {
            if !dir.join(file).is_file() {
                return Err(LiberoError::Dataset(format!(
                    "{}: line {line} names {file}, which is not there",
                    dir.join(pvla_dataset::SAMPLES_FILE).display()
                )));
            }
        }
    }
    Ok((manifest, records.into_iter().map(|(_, r)| r).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options(out: PathBuf) -> DatasetOptions {
        DatasetOptions {
            out,
            n: 1,
            seed: 1,
            suites: Vec::new(),
            tasks: Vec::new(),
            repeat: Vec::new(),
            size: 128,
            render: 256,
            instructed: 0.5,
            reworded: 0.5,
            settle: Settle::default(),
            workers: 1,
        }
    }

    #[test]
    fn bad_options_are_refused_before_the_venv_is_looked_for() {
        let out = std::env::temp_dir().join("pvla-libero-dataset-never-written");
        let mut o = options(out.clone());
        o.instructed = 1.5;
        let e = generate(&o).unwrap_err().to_string();
        assert!(e.contains("`instructed` = 1.5"), "{e}");
        let mut o = options(out);
        o.render = 200;
        let e = generate(&o).unwrap_err().to_string();
        assert!(e.contains("multiple of the image side 128"), "{e}");
    }

    #[test]
    fn a_record_naming_a_missing_file_is_refused_with_its_line() {
        let dir = std::env::temp_dir().join(format!("pvla-libero-check-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut manifest = Manifest::new("test", 1, 1, (4, 4), None);
        manifest.n = 1;
        manifest.create(&dir).unwrap();
        let files = pvla_dataset::SampleFiles::for_id(0);
        let record = SampleRecord {
            id: 0,
            task: "libero_90_09".into(),
            instruction: "put the black bowl on the plate".into(),
            source: "the black bowl".into(),
            goal: "the plate".into(),
            rgb: files.rgb.clone(),
            depth: files.depth.clone(),
            source_mask: files.source_mask.clone(),
            part_mask: files.part_mask.clone(),
            goal_mask: files.goal_mask.clone(),
            pick_point: [0.5, 0.5],
            source_bbox: [0.4, 0.4, 0.6, 0.6],
            part_bbox: [0.45, 0.45, 0.55, 0.55],
            goal_bbox: [0.1, 0.1, 0.3, 0.3],
            place_point: [0.2, 0.2],
            trace: vec![[0.5, 0.5]; WAYPOINTS],
            distractors: Vec::new(),
        };
        let mut writer = pvla_dataset::RecordWriter::create(&dir).unwrap();
        writer.write(&record).unwrap();
        writer.finish().unwrap();
        for file in [
            &files.rgb,
            &files.depth,
            &files.source_mask,
            &files.part_mask,
        ] {
            std::fs::write(dir.join(file), b"png").unwrap();
        }
        let e = check(&dir).unwrap_err().to_string();
        assert!(
            e.contains("line 1 names masks/000000_goal.png, which is not there"),
            "{e}"
        );
        std::fs::write(dir.join(&files.goal_mask), b"png").unwrap();
        let (m, records) = check(&dir).unwrap();
        assert_eq!((m.n, records.len()), (1, 1));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
