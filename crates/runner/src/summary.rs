//! The run's table: success per task and on average (the paper's Spoon,
//! Carrot, Stack, Eggplant, Avg), failures by stage, and mean times.

use std::collections::BTreeMap;
use std::fmt;

use pvla_contracts::FailureStage;
use pvla_executors::remote::{UNREACHABLE_REASON, WORLD_UNREACHABLE_REASON};
use serde::{Deserialize, Serialize};

use crate::record::EpisodeRecord;

/// One task's column.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskSummary {
    pub task: String,
    pub episodes: usize,
    pub successes: usize,
    /// Success rate in percent.
    pub success_rate: f64,
    /// Failed episodes by stage (`grasp`, `transfer`, `place`, `planning`, `other`).
    pub failures: BTreeMap<String, usize>,
    /// Failed episodes whose remote executor or world could not be reached
    /// (counted under `other` as well).
    #[serde(default)]
    pub unreachable: usize,
    /// Mean seconds per episode.
    pub readout_s: f64,
    pub planning_s: f64,
    pub execution_s: f64,
    /// Mean executor calls per episode (policy inference calls, planner segments).
    #[serde(default)]
    pub executor_calls: f64,
    /// Mean controller time per episode: wall clock, and the world's clock.
    #[serde(default)]
    pub controller_s: f64,
    #[serde(default)]
    pub controller_world_s: f64,
}

/// The whole run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub pipeline: String,
    /// What executed the episodes, and from what knowledge.
    pub setup: ExecutionSetup,
    /// `None`: the canonical layouts.
    pub seed: Option<u64>,
    pub tasks: Vec<TaskSummary>,
    /// Mean of the per-task success rates, percent (the paper's Avg).
    pub average_success_rate: f64,
    pub episodes: usize,
}

/// The world, the executor, and where grasps and obstacles came from:
/// printed in the table header and written to `summary.json`, so a figure
/// that used a simulator aid says so.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ExecutionSetup {
    pub world: String,
    pub executor: String,
    /// `perception`, or `simulator` when the world's grasp hint was on.
    pub grasp: String,
    /// `depth`, `simulator` or `none`.
    pub collision: String,
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { 0.0 } else { sum / n as f64 }
}

impl Summary {
    /// Summarise `records` over `tasks` (in that order; a task without
    /// records gets an empty column).
    pub fn new(
        pipeline: String,
        setup: ExecutionSetup,
        seed: Option<u64>,
        tasks: &[String],
        records: &[EpisodeRecord],
    ) -> Self {
        let columns: Vec<TaskSummary> = tasks
            .iter()
            .map(|task| {
                let mine: Vec<&EpisodeRecord> =
                    records.iter().filter(|r| &r.episode.task == task).collect();
                let successes = mine.iter().filter(|r| r.success).count();
                let mut failures: BTreeMap<String, usize> = FailureStage::ALL
                    .iter()
                    .map(|s| (s.as_str().to_string(), 0))
                    .collect();
                for r in mine.iter().filter(|r| !r.success) {
                    let stage = r.failure.as_ref().map_or(FailureStage::Other, |f| f.stage);
                    *failures.entry(stage.as_str().to_string()).or_default() += 1;
                }
                TaskSummary {
                    task: task.clone(),
                    episodes: mine.len(),
                    successes,
                    success_rate: if mine.is_empty() {
                        0.0
                    } else {
                        100.0 * successes as f64 / mine.len() as f64
                    },
                    failures,
                    unreachable: mine.iter().filter(|r| is_unreachable(r)).count(),
                    readout_s: mean(mine.iter().map(|r| r.readout_s)),
                    planning_s: mean(mine.iter().map(|r| r.planning_s)),
                    execution_s: mean(mine.iter().map(|r| r.execution_s)),
                    executor_calls: mean(mine.iter().map(|r| f64::from(r.executor_calls))),
                    controller_s: mean(mine.iter().map(|r| r.controller_s)),
                    controller_world_s: mean(mine.iter().map(|r| r.controller_world_s)),
                }
            })
            .collect();
        Summary {
            pipeline,
            setup,
            seed,
            average_success_rate: mean(
                columns
                    .iter()
                    .filter(|c| c.episodes > 0)
                    .map(|c| c.success_rate),
            ),
            episodes: records.len(),
            tasks: columns,
        }
    }
}

/// A failure recorded because a remote component did not answer.
fn is_unreachable(record: &EpisodeRecord) -> bool {
    record.failure.as_ref().is_some_and(|f| {
        f.reason.starts_with(UNREACHABLE_REASON) || f.reason.starts_with(WORLD_UNREACHABLE_REASON)
    })
}

/// The paper's column name of a Bridge task key.
fn column_name(task: &str) -> &str {
    match task {
        "spoon_on_towel" => "Spoon",
        "carrot_on_plate" => "Carrot",
        "stack_cube" => "Stack",
        "eggplant_in_basket" => "Eggplant",
        other => other,
    }
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let layouts = match self.seed {
            None => "canonical layouts".to_string(),
            Some(s) => format!("randomized layouts, seed {s}"),
        };
        writeln!(
            f,
            "{} ({} episodes, {layouts})",
            self.pipeline, self.episodes
        )?;
        let hint = if self.setup.grasp == "perception" {
            ""
        } else {
            " [DEBUG AID: not a reported figure]"
        };
        writeln!(
            f,
            "world {}, executor {}, grasps from {}{hint}, collision world from {}",
            self.setup.world, self.setup.executor, self.setup.grasp, self.setup.collision
        )?;
        let width = self
            .tasks
            .iter()
            .map(|t| column_name(&t.task).len().max(9))
            .collect::<Vec<_>>();
        let row = |f: &mut fmt::Formatter<'_>, label: &str, cells: Vec<String>, avg: String| {
            write!(f, "{label:<22}")?;
            for (c, w) in cells.iter().zip(&width) {
                write!(f, " {c:>w$}")?;
            }
            writeln!(f, " {avg:>9}")
        };
        row(
            f,
            "",
            self.tasks
                .iter()
                .map(|t| column_name(&t.task).to_string())
                .collect(),
            "Avg".into(),
        )?;
        row(
            f,
            "success",
            self.tasks
                .iter()
                .map(|t| format!("{:.1}%", t.success_rate))
                .collect(),
            format!("{:.1}%", self.average_success_rate),
        )?;
        row(
            f,
            "  episodes",
            self.tasks
                .iter()
                .map(|t| format!("{}/{}", t.successes, t.episodes))
                .collect(),
            format!(
                "{}/{}",
                self.tasks.iter().map(|t| t.successes).sum::<usize>(),
                self.episodes
            ),
        )?;
        for stage in FailureStage::ALL {
            let counts: Vec<usize> = self
                .tasks
                .iter()
                .map(|t| t.failures.get(stage.as_str()).copied().unwrap_or(0))
                .collect();
            let total: usize = counts.iter().sum();
            row(
                f,
                &format!("failed at {stage}"),
                counts.iter().map(usize::to_string).collect(),
                total.to_string(),
            )?;
        }
        let unreachable: Vec<usize> = self.tasks.iter().map(|t| t.unreachable).collect();
        let total: usize = unreachable.iter().sum();
        row(
            f,
            "  of which unreachable",
            unreachable.iter().map(usize::to_string).collect(),
            total.to_string(),
        )?;
        let all = |g: fn(&TaskSummary) -> f64| {
            let n: usize = self.tasks.iter().map(|t| t.episodes).sum();
            if n == 0 {
                0.0
            } else {
                self.tasks
                    .iter()
                    .map(|t| g(t) * t.episodes as f64)
                    .sum::<f64>()
                    / n as f64
            }
        };
        for (label, g, scale, unit) in [
            (
                "readout (mean)",
                (|t: &TaskSummary| t.readout_s) as fn(&TaskSummary) -> f64,
                1e3,
                "ms",
            ),
            ("planning (mean)", |t: &TaskSummary| t.planning_s, 1e3, "ms"),
            (
                "execution (mean)",
                |t: &TaskSummary| t.execution_s,
                1.0,
                "s",
            ),
            (
                "controller (mean)",
                |t: &TaskSummary| t.controller_s,
                1.0,
                "s",
            ),
            (
                "controller, world (mean)",
                |t: &TaskSummary| t.controller_world_s,
                1.0,
                "s",
            ),
            (
                "executor calls (mean)",
                |t: &TaskSummary| t.executor_calls,
                1.0,
                "calls",
            ),
        ] {
            let fmt_v = |v: f64| match unit {
                "ms" => format!("{:.1} ms", v * scale),
                "calls" => format!("{v:.1}"),
                _ => format!("{:.2} s", v * scale),
            };
            row(
                f,
                label,
                self.tasks.iter().map(|t| fmt_v(g(t))).collect(),
                fmt_v(all(g)),
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::PlannedEpisode;
    use pvla_contracts::{ExecuteOutcome, ExecutionTimings, Failure};

    fn record(task: &str, i: u32, failure: Option<FailureStage>) -> EpisodeRecord {
        let outcome = ExecuteOutcome {
            success: failure.is_none(),
            failure: failure.map(|stage| Failure {
                stage,
                reason: "r".into(),
            }),
            trajectory: None,
            timings: ExecutionTimings {
                planning_s: 0.1 * f64::from(i + 1),
                execution_s: 2.0,
            },
        };
        let planned = PlannedEpisode {
            task: task.into(),
            episode: i,
            seed: None,
        };
        EpisodeRecord::new(&planned, Vec::new(), &outcome).with_controller(
            i + 2,
            1.5 * f64::from(i + 1),
            3.0,
        )
    }

    #[test]
    fn rates_failures_and_the_average_of_task_rates() {
        let records = vec![
            record("spoon_on_towel", 0, None),
            record("spoon_on_towel", 1, Some(FailureStage::Grasp)),
            record("carrot_on_plate", 0, None),
            record("carrot_on_plate", 1, None),
            record("carrot_on_plate", 2, None),
            record("carrot_on_plate", 3, Some(FailureStage::Place)),
        ];
        let tasks = vec!["spoon_on_towel".to_string(), "carrot_on_plate".to_string()];
        let setup = |grasp: &str| ExecutionSetup {
            world: "widowx-sim".into(),
            executor: "motion-planner".into(),
            grasp: grasp.into(),
            collision: "depth".into(),
        };
        let s = Summary::new("p.toml".into(), setup("perception"), None, &tasks, &records);
        assert_eq!(s.tasks[0].success_rate, 50.0);
        assert_eq!(s.tasks[1].success_rate, 75.0);
        assert_eq!(s.average_success_rate, 62.5);
        assert_eq!(s.tasks[0].failures["grasp"], 1);
        assert_eq!(s.tasks[1].failures["place"], 1);
        assert!((s.tasks[1].planning_s - 0.25).abs() < 1e-12);
        // Controller accounting: calls i + 2 and 1.5 (i + 1) s over episodes 0..4.
        assert!((s.tasks[1].executor_calls - 3.5).abs() < 1e-12);
        assert!((s.tasks[1].controller_s - 3.75).abs() < 1e-12);
        let table = s.to_string();
        assert!(table.contains("Spoon") && table.contains("Carrot") && table.contains("Avg"));
        assert!(table.contains("62.5%"), "{table}");
        assert!(table.contains("controller (mean)"), "{table}");
        assert!(table.contains("executor calls (mean)"), "{table}");
        assert!(table.contains("grasps from perception"), "{table}");
        assert!(!table.contains("DEBUG AID"), "{table}");
        // A run on the simulator's grasp says so in its header.
        let hinted = Summary::new("p.toml".into(), setup("simulator"), None, &tasks, &records);
        assert!(hinted.to_string().contains("DEBUG AID"));
    }
}
