//! `episodes.jsonl`: one line per finished episode, appended and flushed as
//! each ends, and `run.json`, which says what run the lines belong to.
//!
//! A run killed mid-way leaves every finished episode on disk and at most a
//! partial last line; [`EpisodeLog::resume`] drops that fragment and returns
//! the episodes already recorded, so the resumed run neither redoes nor loses
//! one. Any other line that is not a record is an error naming the line:
//! nothing recorded is rewritten or discarded behind the user's back.

use std::collections::BTreeSet;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use pvla_contracts::{ExecuteOutcome, Failure, GeometryKind, GraspPose, SegmentPlan};
use serde::{Deserialize, Serialize};

use crate::perception::Reading;
use crate::plan::{PlannedEpisode, Shard};
use crate::{Result, RunnerError};

/// Version of the record layout.
pub const RECORD_SCHEMA_VERSION: u32 = 2;

/// Prefix of the failure reason of an `execute` call that returned an error.
pub const EXECUTION_FAILED: &str = "execute failed";

/// What one slot read and where it sent the robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlotRecord {
    pub slot: String,
    pub head: String,
    /// What the head emitted.
    pub kind: GeometryKind,
    /// The query the slot's template built.
    pub query: String,
    /// The normalized image point the slot consumed.
    pub image_point: Option<[f64; 2]>,
    /// The lifted target, robot frame, metres.
    pub position: Option<[f64; 3]>,
    /// The image point at its depth, when the slot's `lift` moved the target
    /// away from it (`compact_top`: `position` is then the block's top centre).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub point_position: Option<[f64; 3]>,
    /// The depth the lift used, metres.
    pub depth_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<Vec<[f64; 2]>>,
    /// A text head's raw answer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub text: Option<String>,
    /// Why the slot gave no target.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
    /// The grasp computed for the slot (with its source).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp: Option<GraspPose>,
    pub readout_s: f64,
}

impl SlotRecord {
    /// The reading's part of the record (position and depth come from the lift).
    pub fn from_reading(slot: &str, query: &str, reading: &Reading) -> Self {
        SlotRecord {
            slot: slot.to_string(),
            head: reading.head.clone(),
            kind: reading.emitted,
            query: query.to_string(),
            image_point: reading.point,
            position: None,
            point_position: None,
            depth_m: None,
            trajectory: reading.trajectory.clone(),
            text: reading.text.clone(),
            failure: reading.failure.clone(),
            grasp: None,
            readout_s: reading.readout_s,
        }
    }
}

/// One line of `episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub schema_version: u32,
    #[serde(flatten)]
    pub episode: PlannedEpisode,
    pub success: bool,
    /// The failed stage and why, when `success` is false.
    pub failure: Option<Failure>,
    pub slots: Vec<SlotRecord>,
    /// Sum of the slots' readout seconds.
    pub readout_s: f64,
    pub planning_s: f64,
    pub execution_s: f64,
    /// Executor calls of the episode (a policy's inference calls, a
    /// planner's segments); 0 when no executor ran.
    #[serde(default)]
    pub executor_calls: u32,
    /// Controller time, wall clock: from the first command to the end of
    /// the episode's step loop (`DriveReport::controller_s`).
    #[serde(default)]
    pub controller_s: f64,
    /// Controller time on the world's clock (`DriveReport::controller_world_s`).
    #[serde(default)]
    pub controller_world_s: f64,
    /// What a planner executor's planner said for each segment it planned
    /// (status and solve time), in order; empty for a policy.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub plans: Vec<SegmentPlan>,
    /// The overlay picture, relative to the run directory.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub overlay: Option<String>,
}

impl EpisodeRecord {
    pub fn new(episode: &PlannedEpisode, slots: Vec<SlotRecord>, outcome: &ExecuteOutcome) -> Self {
        EpisodeRecord {
            schema_version: RECORD_SCHEMA_VERSION,
            episode: episode.clone(),
            success: outcome.success,
            failure: outcome.failure.clone(),
            readout_s: slots.iter().map(|s| s.readout_s).sum(),
            slots,
            planning_s: outcome.timings.planning_s,
            execution_s: outcome.timings.execution_s,
            executor_calls: 0,
            controller_s: 0.0,
            controller_world_s: 0.0,
            plans: Vec::new(),
            overlay: None,
        }
    }

    /// The controller accounting of a driven episode.
    pub fn with_controller(mut self, calls: u32, wall_s: f64, world_s: f64) -> Self {
        self.executor_calls = calls;
        self.controller_s = wall_s;
        self.controller_world_s = world_s;
        self
    }

    /// The planner's answers of a driven episode (`DriveReport::plans`).
    pub fn with_plans(mut self, plans: Vec<SegmentPlan>) -> Self {
        self.plans = plans;
        self
    }
}

/// What a run directory holds (`run.json`): a resume must be the same run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunIdentity {
    /// The pipeline file, as given.
    pub pipeline: PathBuf,
    /// Every episode this directory runs, in order (a shard's slice).
    pub plan: Vec<PlannedEpisode>,
    /// The targets file the slots read instead of the heads.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub targets: Option<PathBuf>,
    /// [`pvla_contracts::Pipeline::fingerprint`]; absent in runs recorded
    /// before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fingerprint: Option<String>,
    /// The run this directory is a slice of, when it is a shard.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardOf>,
}

/// A shard's place in its run: which slice, and the whole run's plan (so
/// `pvla merge` knows what the shards together must hold).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardOf {
    #[serde(flatten)]
    pub shard: Shard,
    pub run_plan: Vec<PlannedEpisode>,
}

/// The first 12 hex digits of a fingerprint, for messages.
pub(crate) fn short(fingerprint: &str) -> &str {
    &fingerprint[..fingerprint.len().min(12)]
}

fn targets_text(targets: Option<&Path>) -> String {
    match targets {
        None => "the heads".into(),
        Some(p) => format!("the targets file {}", p.display()),
    }
}

/// The append-only episode log of a run directory.
pub struct EpisodeLog {
    path: PathBuf,
    file: File,
}

impl EpisodeLog {
    /// Start a fresh run in `dir`. An existing `episodes.jsonl` is refused:
    /// it holds recorded episodes, and only `--resume` may add to it.
    pub fn create(dir: &Path, identity: &RunIdentity) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| RunnerError::io(dir, e))?;
        let path = dir.join("episodes.jsonl");
        if path.exists() {
            return Err(RunnerError::Resume {
                dir: dir.to_path_buf(),
                message: format!(
                    "{} already holds a run; pass --resume to continue it, or choose another --out",
                    path.display()
                ),
            });
        }
        write_identity(dir, identity)?;
        let file = OpenOptions::new()
            .create_new(true)
            .append(true)
            .open(&path)
            .map_err(|e| RunnerError::io(&path, e))?;
        Ok(EpisodeLog { path, file })
    }

    /// Continue the run in `dir`: check it is the same run, drop a partial
    /// last line, and return the records already there.
    pub fn resume(dir: &Path, identity: &RunIdentity) -> Result<(Self, Vec<EpisodeRecord>)> {
        let path = dir.join("episodes.jsonl");
        if !path.exists() {
            return Ok((EpisodeLog::create(dir, identity)?, Vec::new()));
        }
        let identity_path = dir.join("run.json");
        let text = std::fs::read_to_string(&identity_path)
            .map_err(|e| RunnerError::io(&identity_path, e))?;
        let recorded: RunIdentity =
            serde_json::from_str(&text).map_err(|e| RunnerError::io(&identity_path, e))?;
        if recorded.targets != identity.targets {
            return Err(RunnerError::Resume {
                dir: dir.to_path_buf(),
                message: format!(
                    "it holds a run whose points came from {}, not {}",
                    targets_text(recorded.targets.as_deref()),
                    targets_text(identity.targets.as_deref())
                ),
            });
        }
        if let (Some(was), Some(now)) = (&recorded.fingerprint, &identity.fingerprint)
            && was != now
        {
            return Err(RunnerError::Resume {
                dir: dir.to_path_buf(),
                message: format!(
                    "`{}` has changed since the run began (fingerprint {} then, {} now): \
                     start a new run directory",
                    identity.pipeline.display(),
                    short(was),
                    short(now)
                ),
            });
        }
        let shard_of = |i: &RunIdentity| i.shard.as_ref().map(|s| s.shard);
        if shard_of(&recorded) != shard_of(identity) {
            let shown =
                |s: Option<Shard>| s.map_or("the whole run".to_string(), |s| format!("shard {s}"));
            return Err(RunnerError::Resume {
                dir: dir.to_path_buf(),
                message: format!(
                    "it holds {}, not {}",
                    shown(shard_of(&recorded)),
                    shown(shard_of(identity))
                ),
            });
        }
        if recorded.plan != identity.plan {
            return Err(RunnerError::Resume {
                dir: dir.to_path_buf(),
                message: format!(
                    "it holds a run of {} episodes of `{}` with another plan (tasks, episodes or seed differ)",
                    recorded.plan.len(),
                    recorded.pipeline.display()
                ),
            });
        }
        let mut file = OpenOptions::new()
            .read(true)
            .append(true)
            .open(&path)
            .map_err(|e| RunnerError::io(&path, e))?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes)
            .map_err(|e| RunnerError::io(&path, e))?;
        let complete = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        let records = parse_records(&path, &bytes[..complete], &identity.plan)?;
        if complete < bytes.len() {
            // The fragment a kill left behind: the episode it belonged to
            // was not recorded, so the resumed run does it again.
            file.set_len(complete as u64)
                .map_err(|e| RunnerError::io(&path, e))?;
            file.seek(SeekFrom::End(0))
                .map_err(|e| RunnerError::io(&path, e))?;
        }
        Ok((EpisodeLog { path, file }, records))
    }

    /// The records of a finished log, read only: a partial last line (a run
    /// killed mid-episode) is an error here, since only a resume may drop
    /// it.
    pub fn read(path: &Path, plan: &[PlannedEpisode]) -> Result<Vec<EpisodeRecord>> {
        let bytes = std::fs::read(path).map_err(|e| RunnerError::io(path, e))?;
        if !bytes.is_empty() && bytes.last() != Some(&b'\n') {
            return Err(RunnerError::Log {
                path: path.to_path_buf(),
                line: bytes.split(|&b| b == b'\n').count(),
                message: "a partial record: the run was killed mid-episode; resume it first".into(),
            });
        }
        parse_records(path, &bytes, plan)
    }

    /// Append one record and flush it to the file.
    pub fn append(&mut self, record: &EpisodeRecord) -> Result<()> {
        let mut line = serde_json::to_vec(record).expect("records serialize");
        line.push(b'\n');
        self.file
            .write_all(&line)
            .and_then(|()| self.file.flush())
            .and_then(|()| self.file.sync_data())
            .map_err(|e| RunnerError::io(&self.path, e))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// The records of a log's complete lines `bytes`: each must be an episode
/// of `plan`, none twice.
fn parse_records(path: &Path, bytes: &[u8], plan: &[PlannedEpisode]) -> Result<Vec<EpisodeRecord>> {
    let mut records = Vec::new();
    let mut seen = BTreeSet::new();
    for (i, line) in bytes.split(|&b| b == b'\n').enumerate() {
        if line.is_empty() {
            continue;
        }
        let record: EpisodeRecord = serde_json::from_slice(line).map_err(|e| RunnerError::Log {
            path: path.to_path_buf(),
            line: i + 1,
            message: format!("not an episode record: {e}"),
        })?;
        if !plan.contains(&record.episode) {
            return Err(RunnerError::Log {
                path: path.to_path_buf(),
                line: i + 1,
                message: format!("episode {:?} is not in this run's plan", record.episode),
            });
        }
        if !seen.insert(record.episode.clone()) {
            return Err(RunnerError::Log {
                path: path.to_path_buf(),
                line: i + 1,
                message: format!("episode {:?} is recorded twice", record.episode),
            });
        }
        records.push(record);
    }
    Ok(records)
}

fn write_identity(dir: &Path, identity: &RunIdentity) -> Result<()> {
    let path = dir.join("run.json");
    let text = serde_json::to_string_pretty(identity).expect("the run identity serializes");
    std::fs::write(&path, text).map_err(|e| RunnerError::io(&path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use pvla_contracts::ExecutionTimings;

    fn episode(i: u32) -> PlannedEpisode {
        PlannedEpisode {
            task: "t".into(),
            episode: i,
            seed: None,
        }
    }

    fn record(i: u32) -> EpisodeRecord {
        let outcome = ExecuteOutcome {
            success: i.is_multiple_of(2),
            failure: (i % 2 == 1).then(|| Failure {
                stage: pvla_contracts::FailureStage::Grasp,
                reason: "slipped".into(),
            }),
            trajectory: None,
            timings: ExecutionTimings {
                planning_s: 0.5,
                execution_s: 1.0,
            },
        };
        EpisodeRecord::new(&episode(i), Vec::new(), &outcome)
    }

    fn identity(n: u32) -> RunIdentity {
        RunIdentity {
            pipeline: "p.toml".into(),
            plan: (0..n).map(episode).collect(),
            targets: None,
            fingerprint: Some("f".repeat(64)),
            shard: None,
        }
    }

    #[test]
    fn resume_keeps_records_and_drops_a_partial_line() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = EpisodeLog::create(dir.path(), &identity(4)).unwrap();
        log.append(&record(0)).unwrap();
        log.append(&record(1)).unwrap();
        drop(log);
        // A kill in the middle of the third line.
        let path = dir.path().join("episodes.jsonl");
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"{\"schema_version\":1,\"task\":\"t\",\"epi")
            .unwrap();
        drop(f);

        assert!(EpisodeLog::create(dir.path(), &identity(4)).is_err());
        let (mut log, done) = EpisodeLog::resume(dir.path(), &identity(4)).unwrap();
        assert_eq!(done, vec![record(0), record(1)]);
        log.append(&record(2)).unwrap();
        drop(log);
        let (_, done) = EpisodeLog::resume(dir.path(), &identity(4)).unwrap();
        assert_eq!(done, vec![record(0), record(1), record(2)]);
    }

    #[test]
    fn resume_refuses_another_plan_and_corrupt_lines() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = EpisodeLog::create(dir.path(), &identity(3)).unwrap();
        log.append(&record(0)).unwrap();
        drop(log);
        let e = EpisodeLog::resume(dir.path(), &identity(5))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("another plan"), "{e}");

        let path = dir.path().join("episodes.jsonl");
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"not json\n").unwrap();
        drop(f);
        let e = EpisodeLog::resume(dir.path(), &identity(3))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("episodes.jsonl:2"), "{e}");
    }
}
