//! A robot description as the files other planners read: a URDF and a
//! cuRobo robot configuration (`format_version: 2.0`), so that the sim,
//! `pvla-motion` and cuRobo plan one robot.
//!
//! Both are written from a [`RobotDescription`] (for the WidowX 250s, the
//! shipped `robots/wx250s.toml`), never copied from elsewhere:
//!
//! - the URDF holds the chain (joint origins as given, axes, limits,
//!   velocities), the tool frame as a fixed joint (`<ee>` on its parent
//!   link), and each link's collision geometry, which in this crate *is*
//!   its collision spheres (one `<sphere>` per sphere). Effort is not
//!   modelled here and is written as 0; there are no meshes or inertias.
//! - the cuRobo configuration names the URDF, the base link, the tool frame
//!   (`tool_frames`), the collision spheres of every link (the same
//!   spheres: fitted to the links' collision geometry by being it), the
//!   self-collision ignore pairs (links at most two joints apart, and links
//!   whose spheres already touch at the zero or retract configuration, which
//!   the arm's own geometry makes unavoidable), and `cspace` (joint names,
//!   `default_joint_position` = the retract configuration, weights, the
//!   acceleration and jerk bounds below).
//!
//! The arm joints are all the chain has: the fingers are driven by the
//! simulator directly and are in neither file.

use std::fmt::Write;

use glam::DVec3;

use crate::MotionError;
use crate::model::{RobotDescription, RobotModel};

/// cuRobo `cspace.max_acceleration` written for every robot (rad/s²): the
/// value cuRobo's shipped arm configurations use.
pub const CUROBO_MAX_ACCELERATION: f64 = 15.0;
/// cuRobo `cspace.max_jerk` (rad/s³), likewise.
pub const CUROBO_MAX_JERK: f64 = 500.0;

/// The URDF of `description` (checked first).
pub fn urdf(description: &RobotDescription) -> Result<String, MotionError> {
    RobotModel::from_description(description)?;
    let d = description;
    let mut out = String::new();
    let w = &mut out;
    let _ = writeln!(w, "<?xml version=\"1.0\"?>");
    let _ = writeln!(
        w,
        "<!-- Written by `pvla robot export` from pvla-motion's `{}` description; do not edit. -->",
        d.name
    );
    let _ = writeln!(w, "<robot name=\"{}\">", d.name);
    let mut links = vec![d.base_link.clone()];
    links.extend(d.joints.iter().map(|j| j.child.clone()));
    for link in &links {
        let _ = writeln!(w, "  <link name=\"{link}\">");
        for s in d.spheres.iter().filter(|s| &s.link == link) {
            let _ = writeln!(w, "    <collision>");
            let _ = writeln!(
                w,
                "      <origin xyz=\"{}\" rpy=\"0 0 0\"/>",
                triple(s.center)
            );
            let _ = writeln!(
                w,
                "      <geometry><sphere radius=\"{}\"/></geometry>",
                s.radius
            );
            let _ = writeln!(w, "    </collision>");
        }
        let _ = writeln!(w, "  </link>");
    }
    let _ = writeln!(w, "  <link name=\"{}\"/>", d.end_effector.name);
    for j in &d.joints {
        let kind = match j.joint_type {
            crate::JointType::Revolute => "revolute",
            crate::JointType::Prismatic => "prismatic",
        };
        let _ = writeln!(w, "  <joint name=\"{}\" type=\"{kind}\">", j.name);
        let _ = writeln!(w, "    <parent link=\"{}\"/>", j.parent);
        let _ = writeln!(w, "    <child link=\"{}\"/>", j.child);
        let _ = writeln!(
            w,
            "    <origin xyz=\"{}\" rpy=\"{}\"/>",
            triple(j.origin_xyz),
            triple(j.origin_rpy)
        );
        let _ = writeln!(w, "    <axis xyz=\"{}\"/>", triple(j.axis));
        let _ = writeln!(
            w,
            "    <limit lower=\"{}\" upper=\"{}\" velocity=\"{}\" effort=\"{}\"/>",
            j.lower, j.upper, j.velocity, j.effort
        );
        let _ = writeln!(w, "  </joint>");
    }
    let ee = &d.end_effector;
    let _ = writeln!(w, "  <joint name=\"{}_joint\" type=\"fixed\">", ee.name);
    let _ = writeln!(w, "    <parent link=\"{}\"/>", ee.parent);
    let _ = writeln!(w, "    <child link=\"{}\"/>", ee.name);
    let _ = writeln!(
        w,
        "    <origin xyz=\"{}\" rpy=\"{}\"/>",
        triple(ee.xyz),
        triple(ee.rpy)
    );
    let _ = writeln!(w, "  </joint>");
    let _ = writeln!(w, "</robot>");
    Ok(out)
}

/// The cuRobo robot configuration of `description`, naming the URDF at
/// `urdf_path` (relative to the configuration file's directory, which is
/// `asset_root_path`).
pub fn curobo_config(
    description: &RobotDescription,
    urdf_path: &str,
) -> Result<String, MotionError> {
    let model = RobotModel::from_description(description)?;
    let d = description;
    let mut links = vec![d.base_link.clone()];
    links.extend(d.joints.iter().map(|j| j.child.clone()));
    let sphere_links: Vec<usize> = (0..links.len())
        .filter(|&i| d.spheres.iter().any(|s| s.link == links[i]))
        .collect();
    let ignore = self_collision_ignore(&model, &links, &sphere_links);
    let n = d.joints.len();
    let mut out = String::new();
    let w = &mut out;
    let _ = writeln!(
        w,
        "# cuRobo robot configuration (format 2.0), written by `pvla robot export` from\n# pvla-motion's `{}` description; do not edit. Collision spheres are the\n# planner's own (the links' collision geometry); see crates/motion/src/export.rs.",
        d.name
    );
    let _ = writeln!(w, "robot_cfg:");
    let _ = writeln!(w, "  kinematics:");
    let _ = writeln!(w, "    format_version: 2.0");
    let _ = writeln!(w, "    urdf_path: {urdf_path}");
    let _ = writeln!(w, "    asset_root_path: .");
    let _ = writeln!(w, "    base_link: {}", d.base_link);
    let _ = writeln!(w, "    tool_frames:");
    let _ = writeln!(w, "    - {}", d.end_effector.name);
    let _ = writeln!(w, "    lock_joints: null");
    let _ = writeln!(w, "    mesh_link_names: []");
    let _ = writeln!(w, "    collision_link_names:");
    for &i in &sphere_links {
        let _ = writeln!(w, "    - {}", links[i]);
    }
    let _ = writeln!(w, "    collision_sphere_buffer: 0.0");
    let _ = writeln!(w, "    collision_spheres:");
    for &i in &sphere_links {
        let _ = writeln!(w, "      {}:", links[i]);
        for s in d.spheres.iter().filter(|s| s.link == links[i]) {
            let _ = writeln!(
                w,
                "      - center: [{}]\n        radius: {}",
                list(&s.center),
                s.radius
            );
        }
    }
    let _ = writeln!(w, "    self_collision_buffer:");
    for &i in &sphere_links {
        let _ = writeln!(w, "      {}: 0.0", links[i]);
    }
    let _ = writeln!(w, "    self_collision_ignore:");
    for (link, others) in &ignore {
        let _ = writeln!(w, "      {link}:");
        for o in others {
            let _ = writeln!(w, "      - {o}");
        }
    }
    let _ = writeln!(w, "    cspace:");
    let _ = writeln!(w, "      joint_names:");
    for j in &d.joints {
        let _ = writeln!(w, "      - {}", j.name);
    }
    let _ = writeln!(w, "      default_joint_position: [{}]", list(&d.retract));
    let _ = writeln!(w, "      null_space_weight: [{}]", list(&vec![1.0; n]));
    let _ = writeln!(w, "      cspace_distance_weight: [{}]", list(&vec![1.0; n]));
    let _ = writeln!(w, "      max_acceleration: {CUROBO_MAX_ACCELERATION:?}");
    let _ = writeln!(w, "      max_jerk: {CUROBO_MAX_JERK:?}");
    let _ = writeln!(w, "      position_limit_clip: 0.0");
    Ok(out)
}

/// Per link (with spheres), the later links whose collisions with it are
/// not checked.
fn self_collision_ignore(
    model: &RobotModel,
    links: &[String],
    sphere_links: &[usize],
) -> Vec<(String, Vec<String>)> {
    // Link index 0 is the base; link i > 0 is the child of joint i - 1.
    let link_of = |s: &crate::model::LinkSphere| s.joint.map_or(0, |j| j + 1);
    let touching = |q: &[f64], a: usize, b: usize| {
        let fk = model.fk(q);
        let spheres = fk.spheres(model);
        let on = |link: usize| -> Vec<(DVec3, f64)> {
            model
                .spheres
                .iter()
                .zip(&spheres)
                .filter(|(s, _)| link_of(s) == link)
                .map(|(_, (_, c, r))| (*c, *r))
                .collect()
        };
        on(a)
            .iter()
            .any(|(ca, ra)| on(b).iter().any(|(cb, rb)| (*ca - *cb).length() < ra + rb))
    };
    let zero = vec![0.0; model.dof()];
    let mut out = Vec::new();
    for (k, &a) in sphere_links.iter().enumerate() {
        let others: Vec<String> = sphere_links[k + 1..]
            .iter()
            .filter(|&&b| b - a <= 2 || touching(&zero, a, b) || touching(&model.retract, a, b))
            .map(|&b| links[b].clone())
            .collect();
        if !others.is_empty() {
            out.push((links[a].clone(), others));
        }
    }
    out
}

fn triple(v: [f64; 3]) -> String {
    format!("{} {} {}", v[0], v[1], v[2])
}

fn list(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:?}"))
        .collect::<Vec<_>>()
        .join(", ")
}

impl RobotDescription {
    /// The shipped WidowX 250s description (`robots/wx250s.toml`).
    pub fn wx250s() -> RobotDescription {
        // Checked by this crate's tests, like `RobotModel::wx250s`.
        toml::from_str(crate::WX250S_TOML).expect("the shipped wx250s description parses")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_urdf_holds_the_chain_and_the_tool_frame() {
        let d = RobotDescription::wx250s();
        let text = urdf(&d).unwrap();
        for j in &d.joints {
            assert!(text.contains(&format!("<joint name=\"{}\" type=\"revolute\">", j.name)));
        }
        assert!(text.contains("<child link=\"ee_gripper_link\"/>"), "{text}");
        assert_eq!(text.matches("<sphere ").count(), d.spheres.len());
    }

    #[test]
    fn the_curobo_config_ignores_neighbours_and_names_the_tool() {
        let d = RobotDescription::wx250s();
        let text = curobo_config(&d, "wx250s.urdf").unwrap();
        assert!(text.contains("format_version: 2.0"));
        assert!(
            text.contains("tool_frames:\n    - ee_gripper_link\n"),
            "{text}"
        );
        assert!(text.contains("default_joint_position: [0.0, -0.6, 0.3, 0.0, 1.4, 0.0]"));
        // The shoulder turret and the upper arm share a joint: never checked.
        assert!(
            text.contains("      shoulder_link:\n      - upper_arm_link\n"),
            "{text}"
        );
        assert_eq!(text.matches("radius:").count(), d.spheres.len());
    }

    #[test]
    fn a_broken_description_is_refused() {
        let mut d = RobotDescription::wx250s();
        d.joints[1].parent = "nowhere".into();
        assert!(urdf(&d).unwrap_err().to_string().contains("nowhere"));
    }
}
