//! The run's table: success per task and on average (the paper's Spoon,
//! Carrot, Stack, Eggplant, Avg), failures by stage, and mean times.

use std::collections::BTreeMap;
use std::fmt;

use pvla_contracts::{FailureStage, SegmentPlan};
use pvla_remote::{UNREACHABLE_REASON, WORLD_UNREACHABLE_REASON};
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
    /// Planned segments by the planner's status (`Success`, `IK Fail`,
    /// `planner unreachable`, ...); empty for a policy.
    #[serde(default)]
    pub plan_statuses: BTreeMap<String, usize>,
    /// Per planned segment kind, in the run's order (approach, descend, ...).
    #[serde(default)]
    pub segments: Vec<SegmentSummary>,
}

impl TaskSummary {
    /// The segment kind called `name`, if the run planned one.
    pub fn segment(&self, name: &str) -> Option<&SegmentSummary> {
        self.segments.iter().find(|s| s.segment == name)
    }
}

/// One kind of segment (`approach`, `descend`, ...) over a task's episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegmentSummary {
    pub segment: String,
    /// How often it was planned, and how often the planner said `Success`.
    pub planned: usize,
    pub succeeded: usize,
    /// The planner's solve time, seconds: mean and largest (0 when never planned).
    pub mean_solve_s: f64,
    pub max_solve_s: f64,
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
    /// Where the slots' points came from: `heads`, or `file <path>` (a
    /// targets file: an oracle run).
    #[serde(default = "heads")]
    pub targets: String,
}

fn heads() -> String {
    "heads".into()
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
        // Segment kinds in the order they were first planned.
        let mut order: Vec<&str> = Vec::new();
        for p in records.iter().flat_map(|r| &r.plans) {
            if !order.contains(&p.segment.as_str()) {
                order.push(p.segment.as_str());
            }
        }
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
                    plan_statuses: plan_statuses(&mine),
                    segments: order.iter().map(|s| segment_summary(s, &mine)).collect(),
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

fn plan_statuses(records: &[&EpisodeRecord]) -> BTreeMap<String, usize> {
    let mut counts = BTreeMap::new();
    for p in records.iter().flat_map(|r| &r.plans) {
        *counts.entry(p.status.clone()).or_default() += 1;
    }
    counts
}

fn segment_summary(segment: &str, records: &[&EpisodeRecord]) -> SegmentSummary {
    let plans: Vec<&SegmentPlan> = records
        .iter()
        .flat_map(|r| &r.plans)
        .filter(|p| p.segment == segment)
        .collect();
    SegmentSummary {
        segment: segment.to_string(),
        planned: plans.len(),
        succeeded: plans.iter().filter(|p| p.success()).count(),
        mean_solve_s: mean(plans.iter().map(|p| p.solve_time_s)),
        max_solve_s: plans.iter().map(|p| p.solve_time_s).fold(0.0, f64::max),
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

/// The run table's layout: a label column, then one column per task and
/// the all-task column.
struct Table {
    label_width: usize,
    widths: Vec<usize>,
}

impl Table {
    fn row(
        &self,
        f: &mut fmt::Formatter<'_>,
        label: &str,
        cells: Vec<String>,
        all: String,
    ) -> fmt::Result {
        write!(f, "{label:<width$}", width = self.label_width)?;
        for (c, w) in cells.iter().zip(&self.widths) {
            write!(f, " {c:>w$}")?;
        }
        writeln!(f, " {all:>9}")
    }

    /// A row of per-task counts, their sum in the last column.
    fn count_row(
        &self,
        f: &mut fmt::Formatter<'_>,
        label: &str,
        counts: Vec<usize>,
    ) -> fmt::Result {
        let total: usize = counts.iter().sum();
        self.row(
            f,
            label,
            counts.iter().map(usize::to_string).collect(),
            total.to_string(),
        )
    }
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.write_setup(f)?;
        let statuses = self.plan_statuses();
        let table = Table {
            label_width: statuses
                .iter()
                .map(|s| s.len() + "  plans: ".len())
                .fold(22, usize::max),
            widths: self
                .tasks
                .iter()
                .map(|t| column_name(&t.task).len().max(9))
                .collect(),
        };
        self.write_outcomes(f, &table)?;
        self.write_timings(f, &table)?;
        if statuses.is_empty() {
            return Ok(());
        }
        self.write_plans(f, &table, &statuses)
    }
}

impl Summary {
    /// What ran: the pipeline, the layouts, the world, executor and where
    /// grasps, collision world and slot points came from.
    fn write_setup(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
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
        if self.setup.targets != "heads" {
            writeln!(
                f,
                "slot points from {}, not the heads: the execution side alone",
                self.setup.targets
            )?;
        }
        Ok(())
    }

    /// The task header, success and the failures by stage.
    fn write_outcomes(&self, f: &mut fmt::Formatter<'_>, table: &Table) -> fmt::Result {
        table.row(
            f,
            "",
            self.tasks
                .iter()
                .map(|t| column_name(&t.task).to_string())
                .collect(),
            "Avg".into(),
        )?;
        table.row(
            f,
            "success",
            self.tasks
                .iter()
                .map(|t| format!("{:.1}%", t.success_rate))
                .collect(),
            format!("{:.1}%", self.average_success_rate),
        )?;
        table.row(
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
            table.count_row(
                f,
                &format!("failed at {stage}"),
                self.tasks
                    .iter()
                    .map(|t| t.failures.get(stage.as_str()).copied().unwrap_or(0))
                    .collect(),
            )?;
        }
        table.count_row(
            f,
            "  of which unreachable",
            self.tasks.iter().map(|t| t.unreachable).collect(),
        )
    }

    /// Mean times and executor calls per episode, per task and over all
    /// episodes.
    fn write_timings(&self, f: &mut fmt::Formatter<'_>, table: &Table) -> fmt::Result {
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
            table.row(
                f,
                label,
                self.tasks.iter().map(|t| fmt_v(g(t))).collect(),
                fmt_v(all(g)),
            )?;
        }
        Ok(())
    }

    /// A planner executor's segments: how its planner answered, and how
    /// long it took per kind of segment.
    fn write_plans(
        &self,
        f: &mut fmt::Formatter<'_>,
        table: &Table,
        statuses: &[String],
    ) -> fmt::Result {
        table.count_row(
            f,
            "planned segments",
            self.tasks
                .iter()
                .map(|t| t.plan_statuses.values().sum())
                .collect(),
        )?;
        for status in statuses {
            table.count_row(
                f,
                &format!("  plans: {status}"),
                self.tasks
                    .iter()
                    .map(|t| t.plan_statuses.get(status).copied().unwrap_or(0))
                    .collect(),
            )?;
        }
        let segments: Vec<&str> =
            self.tasks
                .iter()
                .flat_map(|t| &t.segments)
                .fold(Vec::new(), |mut order, s| {
                    if !order.contains(&s.segment.as_str()) {
                        order.push(s.segment.as_str());
                    }
                    order
                });
        let ms = |v: f64| format!("{:.1} ms", v * 1e3);
        for segment in segments {
            let (n, sum) = self
                .tasks
                .iter()
                .filter_map(|t| t.segment(segment))
                .fold((0, 0.0), |(n, sum), s| {
                    (n + s.planned, sum + s.mean_solve_s * s.planned as f64)
                });
            table.row(
                f,
                &format!("solve {segment} (mean)"),
                self.tasks
                    .iter()
                    .map(|t| match t.segment(segment) {
                        Some(s) if s.planned > 0 => ms(s.mean_solve_s),
                        _ => "-".into(),
                    })
                    .collect(),
                if n == 0 {
                    "-".into()
                } else {
                    ms(sum / n as f64)
                },
            )?;
        }
        Ok(())
    }

    /// Every planner status of the run: `Success` first, then the others
    /// alphabetically.
    fn plan_statuses(&self) -> Vec<String> {
        let mut all: Vec<String> = self
            .tasks
            .iter()
            .flat_map(|t| t.plan_statuses.keys().cloned())
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .collect();
        all.sort_by_key(|s| (s != SegmentPlan::SUCCESS, s.clone()));
        all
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
            targets: "heads".into(),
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
        // No planner answers, no planning rows.
        assert!(!table.contains("planned segments"), "{table}");
    }

    fn plan(segment: &str, status: &str, solve_time_s: f64) -> SegmentPlan {
        SegmentPlan {
            segment: segment.into(),
            status: status.into(),
            solve_time_s,
        }
    }

    #[test]
    fn planner_statuses_and_solve_times_per_segment() {
        let records = vec![
            record("spoon_on_towel", 0, None).with_plans(vec![
                plan("approach", "Success", 0.010),
                plan("descend", "Success", 0.030),
            ]),
            record("spoon_on_towel", 1, Some(FailureStage::Planning)).with_plans(vec![
                plan("approach", "Success", 0.020),
                plan("descend", "Start state is colliding with world", 0.002),
            ]),
            record("carrot_on_plate", 0, Some(FailureStage::Planning))
                .with_plans(vec![plan("approach", "IK Fail", 0.5)]),
        ];
        let tasks = vec!["spoon_on_towel".to_string(), "carrot_on_plate".to_string()];
        let setup = ExecutionSetup {
            world: "widowx-sim".into(),
            executor: "curobo-planner".into(),
            grasp: "perception".into(),
            collision: "depth".into(),
            targets: "heads".into(),
        };
        let s = Summary::new("p.toml".into(), setup, None, &tasks, &records);
        let spoon = &s.tasks[0];
        assert_eq!(spoon.plan_statuses["Success"], 3);
        assert_eq!(
            spoon.plan_statuses["Start state is colliding with world"],
            1
        );
        assert_eq!(s.tasks[1].plan_statuses["IK Fail"], 1);
        let names: Vec<&str> = spoon.segments.iter().map(|x| x.segment.as_str()).collect();
        assert_eq!(names, ["approach", "descend"]);
        assert_eq!(
            (spoon.segments[0].planned, spoon.segments[0].succeeded),
            (2, 2)
        );
        assert!((spoon.segments[0].mean_solve_s - 0.015).abs() < 1e-12);
        assert_eq!(
            (spoon.segments[1].planned, spoon.segments[1].succeeded),
            (2, 1)
        );
        assert!((spoon.segments[1].max_solve_s - 0.030).abs() < 1e-12);
        // The carrot never got to descend: planned 0, shown as "-".
        assert_eq!(s.tasks[1].segments[1].planned, 0);

        let table = s.to_string();
        let line = |label: &str| {
            table
                .lines()
                .find(|l| l.starts_with(label))
                .unwrap_or_else(|| panic!("no `{label}` row in\n{table}"))
                .split_whitespace()
                .map(str::to_string)
                .collect::<Vec<_>>()
        };
        assert_eq!(line("planned segments")[2..], ["4", "1", "5"]);
        assert_eq!(line("  plans: Success")[2..], ["3", "0", "3"]);
        assert_eq!(line("  plans: IK Fail")[3..], ["0", "1", "1"]);
        assert_eq!(
            line("  plans: Start state is colliding with world")[7..],
            ["1", "0", "1"]
        );
        // Success first, then the other statuses alphabetically.
        let order: Vec<&str> = table
            .lines()
            .filter(|l| l.starts_with("  plans: "))
            .collect();
        assert!(order[0].starts_with("  plans: Success") && order[1].contains("IK Fail"));
        // Means per segment over the planned ones; the average weights by count.
        assert_eq!(
            line("solve approach (mean)")[3..],
            ["15.0", "ms", "500.0", "ms", "176.7", "ms"]
        );
        assert_eq!(
            line("solve descend (mean)")[3..],
            ["16.0", "ms", "-", "16.0", "ms"]
        );
        // summary.json carries the same.
        let json: serde_json::Value = serde_json::to_value(&s).unwrap();
        assert_eq!(json["tasks"][0]["plan_statuses"]["Success"], 3);
        assert_eq!(json["tasks"][0]["segments"][1]["segment"], "descend");
    }
}
