//! What an executor sends to a world.
//!
//! Four commands cover the executors of the design: a planner sends timed
//! joint trajectories and gripper commands; a policy sends the action chunks
//! it emits, either end-effector deltas (Bridge, NORA-1.5, pi0.5 LIBERO) or
//! joint velocities plus gripper (pi0.5 DROID), each at its control rate.
//! A world says which it accepts (`WorldDescription::commands`) and refuses
//! the others.

use serde::{Deserialize, Serialize};

use crate::error::InterfaceError;
use crate::execution::JointTrajectory;

/// One command for a world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Command {
    /// Follow these joint positions, one row every `dt` seconds. The first
    /// row is where the trajectory starts (the robot's state when it was
    /// planned); the world interpolates between rows.
    JointTrajectory(JointTrajectory),
    /// Open or close the gripper; the world waits until the fingers stop.
    Gripper(GripperCommand),
    /// A chunk of end-effector deltas, one every `1 / rate_hz` seconds.
    EndEffectorDeltas(EndEffectorDeltas),
    /// A chunk of joint velocities plus gripper positions.
    JointVelocities(JointVelocities),
}

/// The kind of a [`Command`], as descriptions list them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandKind {
    JointTrajectory,
    Gripper,
    EndEffectorDeltas,
    JointVelocities,
}

impl CommandKind {
    pub const ALL: [CommandKind; 4] = [
        CommandKind::JointTrajectory,
        CommandKind::Gripper,
        CommandKind::EndEffectorDeltas,
        CommandKind::JointVelocities,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            CommandKind::JointTrajectory => "joint_trajectory",
            CommandKind::Gripper => "gripper",
            CommandKind::EndEffectorDeltas => "end_effector_deltas",
            CommandKind::JointVelocities => "joint_velocities",
        }
    }
}

impl std::fmt::Display for CommandKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Open or close.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GripperAction {
    Open,
    Close,
}

/// A gripper command.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GripperCommand {
    pub action: GripperAction,
    /// Grip force limit in newtons when closing; `None`: the world's default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub force_limit_n: Option<f64>,
    /// When opening: how far apart the fingers go, metres (a grasp's
    /// opening, so the inner finger of a rim grasp stays near the wall);
    /// `None`: fully open. A world that cannot open to a width refuses it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub opening_m: Option<f64>,
}

/// End-effector deltas in the robot frame, the action space of Bridge-style
/// policies: each row is `[dx, dy, dz, droll, dpitch, dyaw, gripper]`, the
/// translation in metres and the rotation as extrinsic roll/pitch/yaw
/// (about the robot frame's x, y, z) in radians, applied to the tool pose at
/// the start of the step; `gripper` is the target opening in [0, 1]
/// (1 open, 0 closed; NORA-1.5 and Bridge use this convention).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EndEffectorDeltas {
    /// Control rate: one row every `1 / rate_hz` seconds.
    pub rate_hz: f64,
    pub actions: Vec<[f64; 7]>,
}

/// Joint velocities plus gripper positions, the action space of pi0.5 DROID.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointVelocities {
    /// Control rate: one row every `1 / rate_hz` seconds.
    pub rate_hz: f64,
    /// Names of the joints of each velocity row.
    pub joint_names: Vec<String>,
    /// Radians (or metres) per second, one row per control step.
    pub velocities: Vec<Vec<f64>>,
    /// Gripper target per control step, in [0, 1] (1 open, 0 closed).
    pub gripper: Vec<f64>,
}

impl Command {
    pub fn kind(&self) -> CommandKind {
        match self {
            Command::JointTrajectory(_) => CommandKind::JointTrajectory,
            Command::Gripper(_) => CommandKind::Gripper,
            Command::EndEffectorDeltas(_) => CommandKind::EndEffectorDeltas,
            Command::JointVelocities(_) => CommandKind::JointVelocities,
        }
    }

    /// Check what any world needs of a command: finite values, positive
    /// rates, rows of the declared width, gripper targets in [0, 1].
    pub fn validate(&self) -> Result<(), InterfaceError> {
        let bad = |m: String| Err(InterfaceError::Command(m));
        let rate = |r: f64, what: &str| {
            if r.is_finite() && r > 0.0 {
                Ok(())
            } else {
                Err(InterfaceError::Command(format!(
                    "{what}: rate_hz must be positive and finite, got {r}"
                )))
            }
        };
        match self {
            Command::JointTrajectory(t) => {
                if !(t.dt.is_finite() && t.dt > 0.0) {
                    return bad(format!(
                        "joint_trajectory: dt must be positive and finite, got {}",
                        t.dt
                    ));
                }
                if t.positions.is_empty() {
                    return bad("joint_trajectory: no rows".into());
                }
                for (i, row) in t.positions.iter().enumerate() {
                    if row.len() != t.joint_names.len() {
                        return bad(format!(
                            "joint_trajectory: row {i} has {} values for {} joints",
                            row.len(),
                            t.joint_names.len()
                        ));
                    }
                    if let Some(v) = row.iter().find(|v| !v.is_finite()) {
                        return bad(format!("joint_trajectory: row {i} holds {v}"));
                    }
                }
                Ok(())
            }
            Command::Gripper(g) => match (g.force_limit_n, g.opening_m) {
                (Some(f), _) if !(f.is_finite() && f > 0.0) => bad(format!(
                    "gripper: force_limit_n must be positive and finite, got {f}"
                )),
                (_, Some(w)) if !(w.is_finite() && w > 0.0) => bad(format!(
                    "gripper: opening_m must be positive and finite, got {w}"
                )),
                (_, Some(_)) if g.action == GripperAction::Close => {
                    bad("gripper: opening_m is for opening, not closing".into())
                }
                _ => Ok(()),
            },
            Command::EndEffectorDeltas(d) => {
                rate(d.rate_hz, "end_effector_deltas")?;
                for (i, row) in d.actions.iter().enumerate() {
                    if let Some(v) = row.iter().find(|v| !v.is_finite()) {
                        return bad(format!("end_effector_deltas: action {i} holds {v}"));
                    }
                    if !(0.0..=1.0).contains(&row[6]) {
                        return bad(format!(
                            "end_effector_deltas: action {i} gripper {} is outside [0, 1]",
                            row[6]
                        ));
                    }
                }
                Ok(())
            }
            Command::JointVelocities(j) => {
                rate(j.rate_hz, "joint_velocities")?;
                if j.gripper.len() != j.velocities.len() {
                    return bad(format!(
                        "joint_velocities: {} velocity rows but {} gripper values",
                        j.velocities.len(),
                        j.gripper.len()
                    ));
                }
                for (i, row) in j.velocities.iter().enumerate() {
                    if row.len() != j.joint_names.len() {
                        return bad(format!(
                            "joint_velocities: row {i} has {} values for {} joints",
                            row.len(),
                            j.joint_names.len()
                        ));
                    }
                    if let Some(v) = row.iter().find(|v| !v.is_finite()) {
                        return bad(format!("joint_velocities: row {i} holds {v}"));
                    }
                }
                if let Some(g) = j.gripper.iter().find(|g| !(0.0..=1.0).contains(*g)) {
                    return bad(format!("joint_velocities: gripper {g} is outside [0, 1]"));
                }
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_are_tagged_by_type() {
        let c = Command::Gripper(GripperCommand {
            action: GripperAction::Close,
            force_limit_n: Some(5.0),
            opening_m: None,
        });
        let json = serde_json::to_string(&c).unwrap();
        assert_eq!(
            json,
            r#"{"type":"gripper","action":"close","force_limit_n":5.0}"#
        );
        let back: Command = serde_json::from_str(&json).unwrap();
        assert_eq!(back, c);
        let t: Command = serde_json::from_str(
            r#"{"type":"joint_trajectory","joint_names":["a"],"dt":0.1,"positions":[[0.0],[0.1]]}"#,
        )
        .unwrap();
        assert_eq!(t.kind(), CommandKind::JointTrajectory);
        assert!(t.validate().is_ok());
    }

    #[test]
    fn malformed_commands_are_named() {
        let ragged = Command::JointTrajectory(JointTrajectory {
            joint_names: vec!["a".into(), "b".into()],
            dt: 0.1,
            positions: vec![vec![0.0, 0.0], vec![0.0]],
        });
        let e = ragged.validate().unwrap_err().to_string();
        assert!(e.contains("row 1 has 1 values for 2 joints"), "{e}");
        let deltas = Command::EndEffectorDeltas(EndEffectorDeltas {
            rate_hz: 5.0,
            actions: vec![[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 1.0]],
        });
        assert!(deltas.validate().unwrap_err().to_string().contains("NaN"));
        let gripper = |action, opening_m| {
            Command::Gripper(GripperCommand {
                action,
                force_limit_n: None,
                opening_m,
            })
            .validate()
        };
        assert!(gripper(GripperAction::Open, Some(0.04)).is_ok());
        let e = gripper(GripperAction::Open, Some(-0.01))
            .unwrap_err()
            .to_string();
        assert!(e.contains("opening_m must be positive"), "{e}");
        let e = gripper(GripperAction::Close, Some(0.04))
            .unwrap_err()
            .to_string();
        assert!(e.contains("opening_m is for opening"), "{e}");
        let rate = Command::JointVelocities(JointVelocities {
            rate_hz: 0.0,
            joint_names: vec![],
            velocities: vec![],
            gripper: vec![],
        });
        assert!(rate.validate().unwrap_err().to_string().contains("rate_hz"));
    }
}
