//! Slot targets read from a file instead of the heads (`pvla run --targets`).
//!
//! A targets file gives, per episode, the normalized image point of every
//! contract slot: ground truth written by a world's own tool (an *oracle*
//! run, which tests the execution side: the lift, the grasp from perception,
//! the executor, the world), a human's labels, or a model's points computed
//! elsewhere. Everything after the heads is the run's as usual: the lift
//! with the pipeline's camera and the observation's depth, `lift =
//! "compact_top"`, the grasp from perception, the collision world, the
//! executor, the world's judgement. Only points are read, as from a head.
//!
//! The file is JSON Lines, one episode a line:
//!
//! ```json
//! {"task": "libero_object_00", "episode": 3, "source": "libero ground truth",
//!  "slots": {"pick": {"point": [0.41, 0.57]}, "place": {"point": [0.62, 0.48]}}}
//! ```
//!
//! `seed` (an integer) marks a randomized episode's layout seed; without it
//! the line is the task's fixed layout `episode`. `source` says where the
//! points came from and is copied into each slot's record as its head.
//! A slot may also give `position`, its robot-frame target in metres (a
//! simulator's ground truth has it exactly, where the camera may not see
//! it: the floor of a basket behind its front wall): the run then uses it
//! instead of lifting the point, and the slot's `lift` does not apply. The
//! grasp is computed from the point and the depth image either way. Other
//! keys per slot are for the file's readers and not read. A run checks,
//! before its first episode, that the file has every planned episode and
//! every contract slot.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use pvla_contracts::{GeometryKind, Pipeline};
use serde::Deserialize;

use crate::perception::Reading;
use crate::plan::PlannedEpisode;
use crate::{Result, RunnerError};

/// One line of a targets file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Line {
    task: String,
    episode: u32,
    #[serde(default)]
    seed: Option<u64>,
    source: String,
    slots: BTreeMap<String, SlotLine>,
}

#[derive(Debug, Deserialize)]
struct SlotLine {
    point: [f64; 2],
    #[serde(default)]
    position: Option<[f64; 3]>,
}

/// A slot's target in a file.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FileTarget {
    point: [f64; 2],
    position: Option<[f64; 3]>,
}

/// The targets of one episode.
#[derive(Debug, Clone, PartialEq)]
struct EpisodeTargets {
    source: String,
    points: BTreeMap<String, FileTarget>,
}

/// A targets file, loaded and checked.
#[derive(Debug, Clone)]
pub struct RecordedTargets {
    path: PathBuf,
    episodes: BTreeMap<(String, u32, Option<u64>), EpisodeTargets>,
}

impl RecordedTargets {
    /// Read `path`; a line that does not parse, a point outside the image
    /// (normalized coordinates in [0, 1]) or an episode given twice is an
    /// error naming the line.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| RunnerError::io(path, e))?;
        Self::parse(path, &text)
    }

    /// Read a targets file's `text`, as [`RecordedTargets::load`] reads a
    /// file; `path` is what errors and records name (a program that made
    /// the lines itself, such as a world's oracle in a test, names its own).
    pub fn parse(path: &Path, text: &str) -> Result<Self> {
        let mut episodes = BTreeMap::new();
        let error = |line: usize, message: String| RunnerError::Log {
            path: path.to_path_buf(),
            line,
            message,
        };
        for (index, raw) in text.lines().enumerate() {
            let number = index + 1;
            if raw.trim().is_empty() {
                continue;
            }
            let line: Line = serde_json::from_str(raw)
                .map_err(|e| error(number, format!("not a targets line: {e}")))?;
            for (slot, target) in &line.slots {
                let [x, y] = target.point;
                if !(x.is_finite()
                    && y.is_finite()
                    && (0.0..=1.0).contains(&x)
                    && (0.0..=1.0).contains(&y))
                {
                    return Err(error(
                        number,
                        format!(
                            "slot `{slot}`: point [{x}, {y}] is not a normalized image point (both in [0, 1])"
                        ),
                    ));
                }
                if let Some(p) = target.position.filter(|p| !p.iter().all(|v| v.is_finite())) {
                    return Err(error(
                        number,
                        format!("slot `{slot}`: position {p:?} is not finite"),
                    ));
                }
            }
            let key = (line.task.clone(), line.episode, line.seed);
            let targets = EpisodeTargets {
                source: line.source,
                points: line
                    .slots
                    .into_iter()
                    .map(|(k, v)| {
                        let target = FileTarget {
                            point: v.point,
                            position: v.position,
                        };
                        (k, target)
                    })
                    .collect(),
            };
            if episodes.insert(key, targets).is_some() {
                return Err(error(
                    number,
                    format!(
                        "task `{}` episode {}{} is given a second time",
                        line.task,
                        line.episode,
                        seed_text(line.seed)
                    ),
                ));
            }
        }
        Ok(RecordedTargets {
            path: path.to_path_buf(),
            episodes,
        })
    }

    /// The file this was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every planned episode must have a line, with a point for every
    /// contract slot.
    pub fn check(&self, pipeline: &Pipeline, plan: &[PlannedEpisode]) -> Result<()> {
        for planned in plan {
            let targets = self.episode(planned)?;
            if let Some(slot) = pipeline
                .contract
                .slots
                .iter()
                .find(|s| !targets.points.contains_key(&s.name))
            {
                return Err(self.argument(format!(
                    "task `{}` episode {}{} has no point for slot `{}` (it has {})",
                    planned.task,
                    planned.episode,
                    seed_text(planned.seed),
                    slot.name,
                    names(targets.points.keys())
                )));
            }
        }
        Ok(())
    }

    /// What slot `slot` of `planned` reads: the file's point, as a head's,
    /// and the file's robot-frame position for it when the line gives one.
    pub fn read(
        &self,
        planned: &PlannedEpisode,
        slot: &str,
    ) -> Result<(Reading, Option<[f64; 3]>)> {
        let targets = self.episode(planned)?;
        let target = *targets.points.get(slot).ok_or_else(|| {
            self.argument(format!(
                "task `{}` episode {} has no point for slot `{slot}`",
                planned.task, planned.episode
            ))
        })?;
        let reading = Reading {
            head: targets.source.clone(),
            emitted: GeometryKind::Point,
            point: Some(target.point),
            heatmap: None,
            trajectory: None,
            text: None,
            failure: None,
            readout_s: 0.0,
        };
        Ok((reading, target.position))
    }

    fn episode(&self, planned: &PlannedEpisode) -> Result<&EpisodeTargets> {
        self.episodes
            .get(&(planned.task.clone(), planned.episode, planned.seed))
            .ok_or_else(|| {
                self.argument(format!(
                    "no line for task `{}` episode {}{}",
                    planned.task,
                    planned.episode,
                    seed_text(planned.seed)
                ))
            })
    }

    fn argument(&self, message: String) -> RunnerError {
        RunnerError::Argument {
            argument: format!("--targets {}", self.path.display()),
            message,
        }
    }
}

fn seed_text(seed: Option<u64>) -> String {
    seed.map(|s| format!(" (seed {s})")).unwrap_or_default()
}

fn names<'a>(names: impl Iterator<Item = &'a String>) -> String {
    let all: Vec<String> = names.map(|n| format!("`{n}`")).collect();
    if all.is_empty() {
        "none".into()
    } else {
        all.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("targets.jsonl");
        std::fs::write(&path, text).unwrap();
        (dir, path)
    }

    fn planned(task: &str, episode: u32) -> PlannedEpisode {
        PlannedEpisode {
            task: task.into(),
            episode,
            seed: None,
        }
    }

    #[test]
    fn a_line_gives_each_slot_its_point_and_source() {
        let (_dir, path) = write(
            r#"{"task": "t", "episode": 2, "source": "ground truth", "slots": {"pick": {"point": [0.25, 0.5], "position": [1, 2, 3], "visible": true}, "place": {"point": [1.0, 0.0]}}}"#,
        );
        let targets = RecordedTargets::load(&path).unwrap();
        let (reading, position) = targets.read(&planned("t", 2), "pick").unwrap();
        assert_eq!(reading.point, Some([0.25, 0.5]));
        assert_eq!(position, Some([1.0, 2.0, 3.0]));
        assert_eq!(targets.read(&planned("t", 2), "place").unwrap().1, None);
        assert_eq!(reading.head, "ground truth");
        assert_eq!(reading.emitted, GeometryKind::Point);
        let missing = targets
            .read(&planned("t", 3), "pick")
            .unwrap_err()
            .to_string();
        assert!(
            missing.contains("no line for task `t` episode 3"),
            "{missing}"
        );
        let seeded = PlannedEpisode {
            seed: Some(7),
            ..planned("t", 2)
        };
        assert!(
            targets.read(&seeded, "pick").is_err(),
            "a seeded layout is another episode"
        );
    }

    #[test]
    fn bad_lines_are_refused_naming_the_line() {
        let good = r#"{"task": "t", "episode": 0, "source": "s", "slots": {"pick": {"point": [0.5, 0.5]}}}"#;
        for (second, expected) in [
            (
                r#"{"task": "t", "episode": 1, "source": "s", "slots": {"pick": {"point": [0.5, 1.5]}}}"#,
                "slot `pick`: point [0.5, 1.5] is not a normalized image point",
            ),
            (good, "task `t` episode 0 is given a second time"),
            (
                r#"{"task": "t", "episode": 1, "source": "s", "slots": {"pick": {"point": [0.5, 0.5], "position": [0, 1]}}}"#,
                "invalid length 2",
            ),
            (
                r#"{"task": "t", "episode": 1, "slots": {}}"#,
                "missing field `source`",
            ),
            (
                r#"{"task": "t", "episode": 1, "source": "s", "slot": {}}"#,
                "unknown field `slot`",
            ),
            ("[0.5, 0.5]", "not a targets line"),
        ] {
            let (_dir, path) = write(&format!("{good}\n\n{second}\n"));
            let message = RecordedTargets::load(&path).unwrap_err().to_string();
            assert!(message.contains(":3: "), "names line 3: {message}");
            assert!(message.contains(expected), "{expected}: {message}");
        }
    }
}
