//! How the host reads each JSON answer a plugin gives: parse, then validate.
//! The plugin instances read every answer through these functions, and the
//! robustness corpus below feeds them mutated answers, so what it proves
//! holds for what a plugin can send.

use pvla_interface::{
    ApplyReport, Evaluation, ExecuteStep, ExecutorDescription, GraspPose, SceneBox,
    WorldDescription,
};

use super::{Calls, truncate};
use pvla_execution::{
    ExecutionError, validate_apply_report, validate_evaluation, validate_grasp,
    validate_scene_boxes, validate_step,
};

pub fn executor_description(
    calls: &Calls,
    text: &str,
) -> Result<ExecutorDescription, ExecutionError> {
    let description: ExecutorDescription =
        calls.parse_description("an ExecutorDescription", text)?;
    if description.name.trim().is_empty() {
        return Err(calls.protocol("describe", "returned an empty executor name"));
    }
    Ok(description)
}

pub fn world_description(calls: &Calls, text: &str) -> Result<WorldDescription, ExecutionError> {
    let description: WorldDescription = calls.parse_description("a WorldDescription", text)?;
    if description.name.trim().is_empty() {
        return Err(calls.protocol("describe", "returned an empty world name"));
    }
    Ok(description)
}

pub fn execute_step(calls: &Calls, text: &str) -> Result<ExecuteStep, ExecutionError> {
    let step: ExecuteStep = calls.parse("execute", "an ExecuteStep", text)?;
    validate_step(&step).map_err(|e| calls.protocol("execute", e.to_string()))?;
    Ok(step)
}

pub fn apply_report(calls: &Calls, text: &str) -> Result<ApplyReport, ExecutionError> {
    let report: ApplyReport = calls.parse("apply", "an ApplyReport", text)?;
    validate_apply_report(&report).map_err(|e| calls.protocol("apply", e.to_string()))?;
    Ok(report)
}

pub fn evaluation(calls: &Calls, text: &str) -> Result<Evaluation, ExecutionError> {
    let evaluation: Evaluation = calls.parse("evaluate", "an Evaluation", text)?;
    validate_evaluation(&evaluation).map_err(|e| calls.protocol("evaluate", e.to_string()))?;
    Ok(evaluation)
}

pub fn scene_boxes(calls: &Calls, text: &str) -> Result<Vec<SceneBox>, ExecutionError> {
    let boxes: Vec<SceneBox> = calls.parse("collision_boxes", "a JSON array of SceneBox", text)?;
    validate_scene_boxes(&boxes).map_err(|e| calls.protocol("collision_boxes", e.to_string()))?;
    Ok(boxes)
}

pub fn grasp(calls: &Calls, text: &str) -> Result<GraspPose, ExecutionError> {
    let grasp: GraspPose = calls.parse("grasp_hint", "a GraspPose", text)?;
    validate_grasp(&grasp)
        .map_err(|e| calls.protocol("grasp_hint", format!("{e}: {}", truncate(text))))?;
    Ok(grasp)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::ffi::c_char;
    use std::panic::{AssertUnwindSafe, catch_unwind};
    use std::path::PathBuf;

    use pvla_interface::{
        Command, CommandKind, ConsumedSlot, ExecutorKind, Failure, FailureStage, GeometryKind,
        GraspSource, GripperAction, GripperCommand, JointTrajectory, RobotState,
    };

    use super::*;

    unsafe extern "C" fn no_free(_: *mut c_char) {}

    fn calls() -> Calls {
        Calls {
            path: PathBuf::from("libmutated.so"),
            free_string: no_free,
        }
    }

    /// A valid answer of each kind, as a plugin would send it, with the
    /// reader that takes it.
    #[allow(clippy::type_complexity)]
    fn answers() -> Vec<(
        &'static str,
        String,
        fn(&Calls, &str) -> Result<(), ExecutionError>,
    )> {
        let mut description = serde_json::to_value(ExecutorDescription {
            name: "mutated".into(),
            version: "1.0.0".into(),
            kind: ExecutorKind::Planner,
            slots: vec![ConsumedSlot {
                slot: "pick".into(),
                kind: GeometryKind::Point,
                grasp: true,
            }],
            commands: vec![CommandKind::JointTrajectory, CommandKind::Gripper],
            observe_every_step: false,
            capabilities: vec!["observation".into()],
        })
        .unwrap();
        description[pvla_execution::SCHEMA_VERSION_KEY] =
            serde_json::json!(pvla_interface::EXECUTION_SCHEMA_VERSION);
        let step = ExecuteStep {
            commands: vec![
                Command::JointTrajectory(JointTrajectory {
                    joint_names: vec!["waist".into(), "shoulder".into()],
                    dt: 0.05,
                    positions: vec![vec![0.0, 0.1], vec![0.05, 0.12]],
                }),
                Command::Gripper(GripperCommand {
                    action: GripperAction::Close,
                    force_limit_n: Some(10.0),
                    opening_m: None,
                }),
            ],
            done: true,
            failure: Some(Failure {
                stage: FailureStage::Grasp,
                reason: "slipped".into(),
            }),
            timings: Default::default(),
            plans: Vec::new(),
            observe_next: false,
        };
        let report = ApplyReport {
            robot: RobotState {
                joint_names: vec!["waist".into()],
                positions: vec![0.25],
                end_effector: None,
            },
            time_s: 1.5,
            episode_over: false,
        };
        let verdict = Evaluation {
            success: false,
            failure: step.failure.clone(),
            facts: BTreeMap::from([("grasped".to_string(), true)]),
            time_s: 3.0,
        };
        let boxes = vec![SceneBox {
            name: "towel".into(),
            center: [0.3, 0.0, 0.01],
            half_extents: [0.05, 0.05, 0.005],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        }];
        let grasp = GraspPose {
            position: [0.3, 0.05, 0.03],
            closing_axis: [0.0, 1.0, 0.0],
            yaw: 0.2,
            object_width_m: 0.02,
            opening_m: 0.04,
            support_z: 0.0,
            surface_z: 0.03,
            source: GraspSource::Perception,
            object_centre: None,
        };
        let json = |v: serde_json::Value| v.to_string();
        vec![
            ("describe", json(description), |c, t| {
                executor_description(c, t).map(drop)
            }),
            (
                "execute",
                json(serde_json::to_value(&step).unwrap()),
                |c, t| execute_step(c, t).map(drop),
            ),
            (
                "apply",
                json(serde_json::to_value(&report).unwrap()),
                |c, t| apply_report(c, t).map(drop),
            ),
            (
                "evaluate",
                json(serde_json::to_value(&verdict).unwrap()),
                |c, t| evaluation(c, t).map(drop),
            ),
            (
                "collision_boxes",
                json(serde_json::to_value(&boxes).unwrap()),
                |c, t| scene_boxes(c, t).map(drop),
            ),
            (
                "grasp_hint",
                json(serde_json::to_value(grasp).unwrap()),
                |c, t| super::grasp(c, t).map(drop),
            ),
        ]
    }

    /// SplitMix64, so a failing mutant is reproduced by its index.
    struct Rng(u64);

    impl Rng {
        fn below(&mut self, n: usize) -> usize {
            self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            ((z ^ (z >> 31)) % n.max(1) as u64) as usize
        }
    }

    /// JSON's own alphabet, and numbers a validator must refuse.
    const INSERTS: &[&str] = &[
        "{",
        "}",
        "[",
        "]",
        ",",
        ":",
        "\"",
        "\\",
        "-",
        "0",
        "1e999",
        "-1e999",
        "null",
        "true",
        "NaN",
        "1e-320",
        "18446744073709551616",
        "\"\\ud800\"",
        "[[[[[[[[",
    ];

    fn mutate(text: &str, rng: &mut Rng) -> String {
        let mut s = text.to_string();
        for _ in 0..1 + rng.below(3) {
            // Cut and insert only at character boundaries: a plugin's answer
            // reaches these readers as a `&str` (the host refuses non-UTF-8
            // before).
            let cut = |s: &str, rng: &mut Rng| {
                let bounds: Vec<usize> = (0..=s.len()).filter(|&i| s.is_char_boundary(i)).collect();
                bounds[rng.below(bounds.len())]
            };
            match rng.below(4) {
                0 => s.truncate(cut(&s, rng)),
                1 => {
                    let at = cut(&s, rng);
                    s.insert_str(at, INSERTS[rng.below(INSERTS.len())]);
                }
                2 => {
                    let (a, b) = (cut(&s, rng), cut(&s, rng));
                    let (a, b) = (a.min(b), a.max(b));
                    s.replace_range(a..b, "");
                }
                _ => {
                    // A number replaced by an extreme one.
                    let digits: Vec<usize> = s
                        .match_indices(|c: char| c.is_ascii_digit())
                        .map(|(i, _)| i)
                        .collect();
                    if !digits.is_empty() {
                        let at = digits[rng.below(digits.len())];
                        s.replace_range(at..at + 1, INSERTS[10 + rng.below(6)]);
                    }
                }
            }
        }
        s
    }

    #[test]
    fn ten_thousand_mutated_plugin_answers_are_read_without_a_panic() {
        let calls = calls();
        let answers = answers();
        for (function, text, read) in &answers {
            read(&calls, text).unwrap_or_else(|e| panic!("the {function} sample is valid: {e}"));
        }
        let mut rng = Rng(0x0017_ab1e);
        let (mut accepted, mut refused) = (0, 0);
        for i in 0..10_000 {
            let (function, text, read) = &answers[i % answers.len()];
            let mutant = mutate(text, &mut rng);
            match catch_unwind(AssertUnwindSafe(|| read(&calls, &mutant))) {
                Ok(Ok(())) => accepted += 1,
                Ok(Err(e)) => {
                    let message = e.to_string();
                    assert!(
                        message.contains("libmutated.so") && message.contains(function),
                        "mutant {i}: the refusal names the plugin and the call: {message}"
                    );
                    refused += 1;
                }
                Err(_) => panic!("mutant {i} of the {function} answer panicked: {mutant}"),
            }
        }
        assert!(
            refused > 5_000 && accepted > 100,
            "{accepted} accepted, {refused} refused"
        );
    }
}
