//! Robot descriptions: the shipped file, JSON round trip, and bad files.
#![allow(clippy::unwrap_used)]

use pvla_motion::{MotionError, RobotDescription, RobotModel, WX250S_TOML};

fn wx250s_description() -> RobotDescription {
    toml::from_str(WX250S_TOML).unwrap()
}

#[test]
fn shipped_wx250s_matches_the_reference_chain() {
    let model = RobotModel::wx250s();
    assert_eq!(
        model.joint_names(),
        [
            "waist",
            "shoulder",
            "elbow",
            "forearm_roll",
            "wrist_angle",
            "wrist_rotate"
        ]
    );
    assert_eq!(model.end_effector_name, "ee_gripper_link");
    assert_eq!(model.end_effector_joint, 5);
    assert!((model.joints[2].lower + 2.14675).abs() < 1e-12);
    assert!((model.joints[4].upper - 2.14675).abs() < 1e-12);
    assert!(
        model
            .joints
            .iter()
            .all(|j| (j.velocity - std::f64::consts::PI).abs() < 1e-12)
    );
    assert!(!model.spheres.is_empty());
}

#[test]
fn json_description_loads_the_same_model() {
    let json = serde_json::to_string(&wx250s_description()).unwrap();
    let model = RobotModel::from_json_str(&json, "wx250s.json").unwrap();
    assert_eq!(model, RobotModel::wx250s());
}

fn error_for(edit: impl FnOnce(&mut RobotDescription)) -> MotionError {
    let mut d = wx250s_description();
    edit(&mut d);
    RobotModel::from_description(&d).unwrap_err()
}

#[test]
fn zero_axis_names_the_joint() {
    let err = error_for(|d| d.joints[3].axis = [0.0, 0.0, 0.0]);
    assert!(matches!(err, MotionError::ZeroAxis { .. }), "{err:?}");
    assert!(err.to_string().contains("forearm_roll"), "{err}");
}

#[test]
fn unknown_parent_names_the_joint_and_the_link() {
    let err = error_for(|d| d.joints[2].parent = "upper_arm".to_string());
    let message = err.to_string();
    assert!(
        message.contains("elbow") && message.contains("`upper_arm`"),
        "{message}"
    );
}

#[test]
fn nan_in_toml_names_the_joint_and_field() {
    let text = WX250S_TOML.replacen(
        "origin_xyz = [0.175, 0.0, 0.0]",
        "origin_xyz = [nan, 0.0, 0.0]",
        1,
    );
    let err = RobotModel::from_toml_str(&text, "bad.toml").unwrap_err();
    let message = err.to_string();
    assert!(
        message.contains("forearm_roll")
            && message.contains("origin_xyz")
            && message.contains("NaN"),
        "{message}"
    );
}

#[test]
fn inverted_limits_and_bad_velocity_are_errors() {
    let err = error_for(|d| {
        d.joints[1].lower = 1.0;
        d.joints[1].upper = -1.0;
    });
    assert!(err.to_string().contains("shoulder"), "{err}");
    let err = error_for(|d| d.joints[0].velocity = 0.0);
    assert!(err.to_string().contains("waist"), "{err}");
}

#[test]
fn sphere_on_unknown_link_and_bad_retract_are_errors() {
    let err = error_for(|d| d.spheres[0].link = "elbow_link".to_string());
    assert!(err.to_string().contains("elbow_link"), "{err}");
    let err = error_for(|d| d.retract[2] = 3.0);
    assert!(err.to_string().contains("elbow"), "{err}");
    let err = error_for(|d| {
        d.retract.pop();
    });
    assert!(err.to_string().contains("retract"), "{err}");
}

#[test]
fn syntax_errors_name_the_file() {
    let err = RobotModel::from_toml_str("name = ", "robots/broken.toml").unwrap_err();
    assert!(err.to_string().contains("robots/broken.toml"), "{err}");
    let err = RobotModel::from_toml_str(
        &WX250S_TOML.replacen("type = \"revolute\"", "type = \"helical\"", 1),
        "robots/helical.toml",
    )
    .unwrap_err();
    assert!(err.to_string().contains("helical"), "{err}");
}
