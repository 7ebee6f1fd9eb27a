//! The labelled grounding data set, as files.
//!
//! A data set is a directory:
//!
//! - `manifest.json`: [`Manifest`] (`schema_version` [`SCHEMA_VERSION`],
//!   who wrote it, its seed, the sample count, the image size and the camera);
//! - `samples.jsonl`: one [`SampleRecord`] per line, in id order;
//! - `rgb/`, `depth/`, `masks/`: each sample's images, named by
//!   [`SampleFiles::for_id`] and referred to by relative path from its record.
//!
//! Every coordinate is normalized (x right, y down, in [0, 1], pixel centres
//! at `i / (size - 1)`). This crate is the one definition of those files: the
//! WidowX sim's generator and the synthetic writer write through it, and
//! training reads through it, so a field cannot drift between writer and
//! reader. A value outside [0, 1], a box with min > max, a wrong trace length
//! or a record that does not parse is an error naming the file and line.
//! Images are decoded by the reader (training), which checks their size
//! against the manifest.

use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use pvla_interface::CameraModel;

/// Version of the data set's files; a reader refuses any other.
pub const SCHEMA_VERSION: u32 = 1;
/// The manifest's file name.
pub const MANIFEST_FILE: &str = "manifest.json";
/// The records' file name.
pub const SAMPLES_FILE: &str = "samples.jsonl";
/// The image directories a writer creates.
pub const IMAGE_DIRS: [&str; 3] = ["rgb", "depth", "masks"];

/// What can go wrong reading or writing a data set; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A file does not follow the schema; the message names the line and field.
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
}

/// This crate's result.
pub type Result<T> = std::result::Result<T, DatasetError>;

fn io_error(path: &Path, source: std::io::Error) -> DatasetError {
    DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn format_error(path: &Path, message: impl Into<String>) -> DatasetError {
    DatasetError::Format {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Who wrote the data set (name and version).
    pub generator: String,
    /// The generator's seed.
    pub seed: u64,
    /// Number of samples.
    pub n: usize,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The camera that took the images, when there was one (a synthetic
    /// writer has none: grounding works in image space).
    #[serde(default)]
    pub camera: Option<CameraModel>,
    /// The scenes and words drawn, when not SimplerEnv's alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_mix: Option<SceneMix>,
}

/// Which scenes and words a generator draws, as fractions of the samples.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneMix {
    /// Instructed scenes: the named source and goal among other sources and
    /// goals (recorded as candidate distractors), so the words decide.
    pub instructed: f64,
    /// Reworded instructions: source and goal named by other phrases that
    /// are unique in the scene (colour, noun, category).
    pub reworded: f64,
}

impl SceneMix {
    /// Refuses fractions outside [0, 1], naming the field.
    pub fn validate(&self) -> std::result::Result<(), String> {
        for (name, f) in [("instructed", self.instructed), ("reworded", self.reworded)] {
            if !(0.0..=1.0).contains(&f) {
                return Err(format!(
                    "scene mix: `{name}` = {f} is not a fraction in [0, 1]"
                ));
            }
        }
        Ok(())
    }
}

impl Manifest {
    /// A manifest of the current schema.
    pub fn new(
        generator: impl Into<String>,
        seed: u64,
        n: usize,
        (width, height): (u32, u32),
        camera: Option<CameraModel>,
    ) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            generator: generator.into(),
            seed,
            n,
            width,
            height,
            camera,
            scene_mix: None,
        }
    }

    /// Reads `DIR/manifest.json`, refusing another schema version.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join(MANIFEST_FILE);
        let text = fs::read_to_string(&path).map_err(|e| io_error(&path, e))?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| format_error(&path, e.to_string()))?;
        if manifest.schema_version != SCHEMA_VERSION {
            return Err(format_error(
                &path,
                format!(
                    "schema_version {} is not supported (expected {SCHEMA_VERSION})",
                    manifest.schema_version
                ),
            ));
        }
        if manifest.width < 2 || manifest.height < 2 {
            return Err(format_error(
                &path,
                format!(
                    "image size {}x{} is too small (2x2 at least: normalized coordinates divide by size - 1)",
                    manifest.width, manifest.height
                ),
            ));
        }
        Ok(manifest)
    }

    /// Creates `dir` with its image directories and writes `DIR/manifest.json`.
    pub fn create(&self, dir: &Path) -> Result<()> {
        for sub in IMAGE_DIRS {
            let d = dir.join(sub);
            fs::create_dir_all(&d).map_err(|e| io_error(&d, e))?;
        }
        let path = dir.join(MANIFEST_FILE);
        let text =
            serde_json::to_string_pretty(self).map_err(|e| format_error(&path, e.to_string()))?;
        fs::write(&path, text).map_err(|e| io_error(&path, e))
    }
}

/// What a distractor could be in another instruction of the same scene: a
/// source another task picks, or a goal another task places on. These are
/// the in-scene negatives of training and the targets of the counterfactual
/// check (name this one instead: the readout must move to it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CandidateRole {
    Source,
    Goal,
}

/// An object in the scene that is neither the source nor the goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Distractor {
    /// Its description, as an instruction would name it (unique in the scene).
    pub description: String,
    /// Its normalized box `[x0, y0, x1, y1]`.
    pub bbox: [f32; 4],
    /// Set when it is another task's source or goal; absent for clutter.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub role: Option<CandidateRole>,
    /// With a role: the sample's instruction with this object named in
    /// place of the source (role `source`) or of the goal (role `goal`),
    /// for the counterfactual check.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instruction: Option<String>,
}

/// One line of `samples.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleRecord {
    /// Sample id (its line's order; names its files).
    pub id: u32,
    /// Task key (`spoon_on_towel`, ...).
    pub task: String,
    /// The task instruction.
    pub instruction: String,
    /// Source object description.
    pub source: String,
    /// Goal description.
    pub goal: String,
    /// RGB image (8-bit RGB PNG), relative to the data set's directory.
    pub rgb: String,
    /// Depth image (16-bit millimetres PNG; not read by grounding).
    pub depth: String,
    /// Source object mask (8-bit grey PNG, non-zero inside).
    pub source_mask: String,
    /// Functional part mask.
    pub part_mask: String,
    /// Goal region mask.
    pub goal_mask: String,
    /// PICK contact on the functional part.
    pub pick_point: [f32; 2],
    /// Source box.
    pub source_bbox: [f32; 4],
    /// Functional part box.
    pub part_bbox: [f32; 4],
    /// Goal box.
    pub goal_bbox: [f32; 4],
    /// PLACE target.
    pub place_point: [f32; 2],
    /// Waypoints of the source along a successful episode.
    pub trace: Vec<[f32; 2]>,
    /// The other objects in the scene.
    #[serde(default)]
    pub distractors: Vec<Distractor>,
}

/// The image files of one sample, relative to the data set's directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SampleFiles {
    pub rgb: String,
    pub depth: String,
    pub source_mask: String,
    pub part_mask: String,
    pub goal_mask: String,
}

impl SampleFiles {
    /// The names every writer gives sample `id`'s images.
    pub fn for_id(id: u32) -> Self {
        let stem = format!("{id:06}");
        Self {
            rgb: format!("rgb/{stem}.png"),
            depth: format!("depth/{stem}.png"),
            source_mask: format!("masks/{stem}_source.png"),
            part_mask: format!("masks/{stem}_part.png"),
            goal_mask: format!("masks/{stem}_goal.png"),
        }
    }
}

fn check_unit(field: &str, values: &[f32]) -> std::result::Result<(), String> {
    match values.iter().find(|v| !(0.0..=1.0).contains(*v)) {
        Some(v) => Err(format!("`{field}` value {v} is outside [0, 1]")),
        None => Ok(()),
    }
}

fn check_box(field: &str, b: &[f32; 4]) -> std::result::Result<(), String> {
    check_unit(field, b)?;
    if b[0] > b[2] || b[1] > b[3] {
        return Err(format!("`{field}` {b:?} has min > max"));
    }
    Ok(())
}

impl SampleRecord {
    /// The checks of the schema: points and boxes normalized, boxes ordered,
    /// `waypoints` trace points. The message names the field and value.
    pub fn validate(&self, waypoints: usize) -> std::result::Result<(), String> {
        check_unit("pick_point", &self.pick_point)?;
        check_unit("place_point", &self.place_point)?;
        check_box("source_bbox", &self.source_bbox)?;
        check_box("part_bbox", &self.part_bbox)?;
        check_box("goal_bbox", &self.goal_bbox)?;
        if self.trace.len() != waypoints {
            return Err(format!(
                "`trace` has {} waypoints, expected {waypoints}",
                self.trace.len()
            ));
        }
        for p in &self.trace {
            check_unit("trace", p)?;
        }
        for d in &self.distractors {
            check_box("distractors.bbox", &d.bbox)?;
            if d.role.is_some() != d.instruction.is_some() {
                return Err(format!(
                    "distractor {:?}: `role` and `instruction` go together (a candidate has both, clutter neither)",
                    d.description
                ));
            }
        }
        Ok(())
    }
}

/// Reads `DIR/samples.jsonl`: each record with its 1-based line number,
/// validated (traces of `waypoints` points), at most `limit` of them. No
/// record at all is an error.
pub fn read_records(
    dir: &Path,
    limit: Option<usize>,
    waypoints: usize,
) -> Result<Vec<(usize, SampleRecord)>> {
    let path = dir.join(SAMPLES_FILE);
    let text = fs::read_to_string(&path).map_err(|e| io_error(&path, e))?;
    let mut records = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        if limit.is_some_and(|l| records.len() >= l) {
            break;
        }
        let line_no = i + 1;
        let record: SampleRecord = serde_json::from_str(line)
            .map_err(|e| format_error(&path, format!("line {line_no}: {e}")))?;
        record
            .validate(waypoints)
            .map_err(|m| format_error(&path, format!("line {line_no}: {m}")))?;
        records.push((line_no, record));
    }
    if records.is_empty() {
        return Err(format_error(&path, "the data set has no samples"));
    }
    Ok(records)
}

/// Writes `DIR/samples.jsonl` one record at a time, in the order given.
pub struct RecordWriter {
    path: PathBuf,
    file: BufWriter<fs::File>,
}

impl RecordWriter {
    /// Creates (or truncates) `DIR/samples.jsonl`.
    pub fn create(dir: &Path) -> Result<Self> {
        let path = dir.join(SAMPLES_FILE);
        let file = fs::File::create(&path).map_err(|e| io_error(&path, e))?;
        Ok(Self {
            path,
            file: BufWriter::new(file),
        })
    }

    /// Appends one record; it must pass [`SampleRecord::validate`] with its
    /// own trace length (a writer never writes what a reader refuses).
    pub fn write(&mut self, record: &SampleRecord) -> Result<()> {
        record
            .validate(record.trace.len())
            .map_err(|m| format_error(&self.path, format!("sample {}: {m}", record.id)))?;
        let line =
            serde_json::to_string(record).map_err(|e| format_error(&self.path, e.to_string()))?;
        writeln!(self.file, "{line}").map_err(|e| io_error(&self.path, e))
    }

    /// Flushes the file, so that every record written is on disk.
    pub fn finish(mut self) -> Result<()> {
        self.file.flush().map_err(|e| io_error(&self.path, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(id: u32) -> SampleRecord {
        let files = SampleFiles::for_id(id);
        SampleRecord {
            id,
            task: "carrot_on_plate".into(),
            instruction: "put carrot on plate".into(),
            source: "the carrot".into(),
            goal: "the plate".into(),
            rgb: files.rgb,
            depth: files.depth,
            source_mask: files.source_mask,
            part_mask: files.part_mask,
            goal_mask: files.goal_mask,
            pick_point: [0.2, 0.3],
            source_bbox: [0.1, 0.2, 0.3, 0.4],
            part_bbox: [0.1, 0.2, 0.2, 0.4],
            goal_bbox: [0.6, 0.2, 0.8, 0.5],
            place_point: [0.7, 0.3],
            trace: vec![[0.2, 0.3], [0.7, 0.3]],
            distractors: vec![
                Distractor {
                    description: "the spoon".into(),
                    bbox: [0.4, 0.7, 0.5, 0.9],
                    role: Some(CandidateRole::Source),
                    instruction: Some("put the spoon on the plate".into()),
                },
                Distractor {
                    description: "the red ball".into(),
                    bbox: [0.0, 0.7, 0.1, 0.9],
                    role: None,
                    instruction: None,
                },
            ],
        }
    }

    #[test]
    fn records_and_manifest_round_trip_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let manifest = Manifest::new("test", 3, 2, (32, 24), None);
        manifest.create(dir.path()).unwrap();
        assert!(IMAGE_DIRS.iter().all(|d| dir.path().join(d).is_dir()));
        let mut w = RecordWriter::create(dir.path()).unwrap();
        w.write(&record(0)).unwrap();
        w.write(&record(1)).unwrap();
        w.finish().unwrap();
        assert_eq!(Manifest::read(dir.path()).unwrap(), manifest);
        let read = read_records(dir.path(), None, 2).unwrap();
        assert_eq!(read, vec![(1, record(0)), (2, record(1))]);
        assert_eq!(read_records(dir.path(), Some(1), 2).unwrap().len(), 1);
    }

    #[test]
    fn bad_files_are_named_with_line_and_field() {
        let dir = tempfile::tempdir().unwrap();
        Manifest::new("test", 3, 2, (32, 24), None)
            .create(dir.path())
            .unwrap();
        let mut bad = record(1);
        bad.place_point = [1.5, 0.2];
        let good = serde_json::to_string(&record(0)).unwrap();
        let lines = [good, serde_json::to_string(&bad).unwrap()].join("\n");
        std::fs::write(dir.path().join(SAMPLES_FILE), lines).unwrap();
        let err = read_records(dir.path(), None, 2).unwrap_err().to_string();
        assert!(
            err.contains("samples.jsonl: line 2: `place_point` value 1.5"),
            "{err}"
        );
        let err = read_records(dir.path(), None, 8).unwrap_err().to_string();
        assert!(
            err.contains("line 1: `trace` has 2 waypoints, expected 8"),
            "{err}"
        );
        // The writer refuses what the reader would.
        let mut w = RecordWriter::create(dir.path()).unwrap();
        let err = w.write(&bad).unwrap_err().to_string();
        assert!(err.contains("sample 1: `place_point`"), "{err}");
        // Another schema version, and an empty data set.
        let m = dir.path().join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&m).unwrap();
        std::fs::write(
            &m,
            text.replace("\"schema_version\": 1", "\"schema_version\": 7"),
        )
        .unwrap();
        let err = Manifest::read(dir.path()).unwrap_err().to_string();
        assert!(err.contains("schema_version 7 is not supported"), "{err}");
        std::fs::write(dir.path().join(SAMPLES_FILE), "\n").unwrap();
        let err = read_records(dir.path(), None, 2).unwrap_err().to_string();
        assert!(err.contains("no samples"), "{err}");
    }
}
