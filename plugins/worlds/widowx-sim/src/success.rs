//! The Bridge success checks (REFERENCE.md section 2), as pure functions of
//! what the simulator measured, so that they can be tested on their own.
//!
//! `xy_flag`: |dxy(src, target)| <= |target half-extent xy| + 3 mm.
//! `z_flag`: the source is above the target's centre (dz > 0) and the gap
//! `dz - target half-height - source half-height` is at most the task's
//! threshold (2 cm, 6 cm for the eggplant). The lower bound is SimplerEnv's
//! `offset_z > 0`: a source resting on the target has a gap of zero or, with
//! the solver's small penetration or inside a basket whose rim is higher than
//! its floor, slightly below zero, and must still count.
//! Carrot and stack also require the source to touch nothing but the target
//! or the robot. Grasp flags are reported alongside; they do not decide success.

use glam::DVec3;

/// Gap added to the target's xy half-extent, metres.
pub const XY_TOLERANCE: f64 = 0.003;
/// Control steps of continuous grasp that count as a consecutive grasp.
pub const CONSECUTIVE_GRASP_STEPS: u32 = 5;

/// What the simulator measured at one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Source and target bounding-box centres, robot frame.
    pub source_position: DVec3,
    pub target_position: DVec3,
    /// Bounding-box half extents in each object's own frame.
    pub source_half_extents: DVec3,
    pub target_half_extents: DVec3,
    /// The source touches something other than the target or the robot.
    pub source_touches_other: bool,
    /// Both fingers touch the source.
    pub grasped: bool,
}

/// The flags of one check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SuccessFlags {
    pub xy_flag: bool,
    pub z_flag: bool,
    /// True when the task has no contact rule or the rule holds.
    pub contact_flag: bool,
    pub grasped: bool,
    pub consecutive_grasp: bool,
    pub success: bool,
}

/// The thresholds of one task.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Criteria {
    pub z_threshold: f64,
    pub exclusive_contact: bool,
}

/// Evaluate one step. `grasp_steps` is the number of consecutive control steps
/// (this one included) with both fingers on the source.
pub fn check(criteria: &Criteria, m: &Measurement, grasp_steps: u32) -> SuccessFlags {
    let offset = m.source_position - m.target_position;
    let xy_flag =
        offset.truncate().length() <= m.target_half_extents.truncate().length() + XY_TOLERANCE;
    let gap = offset.z - m.target_half_extents.z - m.source_half_extents.z;
    let z_flag = offset.z > 0.0 && gap <= criteria.z_threshold;
    let contact_flag = !criteria.exclusive_contact || !m.source_touches_other;
    SuccessFlags {
        xy_flag,
        z_flag,
        contact_flag,
        grasped: m.grasped,
        consecutive_grasp: grasp_steps >= CONSECUTIVE_GRASP_STEPS,
        success: xy_flag && z_flag && contact_flag,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CUBE: DVec3 = DVec3::splat(0.015);
    const STACK: Criteria = Criteria {
        z_threshold: 0.02,
        exclusive_contact: true,
    };

    fn on_target(dx: f64, dz: f64) -> Measurement {
        Measurement {
            source_position: DVec3::new(0.3 + dx, 0.0, 0.015 + dz),
            target_position: DVec3::new(0.3, 0.0, 0.015),
            source_half_extents: CUBE,
            target_half_extents: CUBE,
            source_touches_other: false,
            grasped: false,
        }
    }

    #[test]
    fn source_resting_on_target_passes() {
        // Resting with 0.5 mm solver penetration still counts.
        let flags = check(&STACK, &on_target(0.004, 0.0295), 0);
        assert!(flags.success, "{flags:?}");
    }

    #[test]
    fn source_beside_target_fails() {
        let flags = check(&STACK, &on_target(0.03, 0.0), 0);
        assert!(
            !flags.xy_flag && !flags.z_flag && !flags.success,
            "{flags:?}"
        );
        // Just outside the xy bound: norm(0.015, 0.015) + 0.003 = 0.0242.
        let flags = check(&STACK, &on_target(0.025, 0.03), 0);
        assert!(
            !flags.xy_flag && flags.z_flag && !flags.success,
            "{flags:?}"
        );
    }

    #[test]
    fn floating_source_fails() {
        let flags = check(&STACK, &on_target(0.0, 0.03 + 0.021), 0);
        assert!(
            flags.xy_flag && !flags.z_flag && !flags.success,
            "{flags:?}"
        );
        // The eggplant's looser threshold lets 5 cm pass.
        let loose = Criteria {
            z_threshold: 0.06,
            exclusive_contact: false,
        };
        assert!(check(&loose, &on_target(0.0, 0.08), 0).success);
    }

    #[test]
    fn touching_the_table_fails_the_contact_rule() {
        let mut m = on_target(0.0, 0.03);
        m.source_touches_other = true;
        assert!(!check(&STACK, &m, 0).success);
        let loose = Criteria {
            z_threshold: 0.02,
            exclusive_contact: false,
        };
        assert!(check(&loose, &m, 0).success);
    }

    #[test]
    fn consecutive_grasp_needs_five_steps() {
        let mut m = on_target(0.0, 0.1);
        m.grasped = true;
        assert!(!check(&STACK, &m, 4).consecutive_grasp);
        assert!(check(&STACK, &m, 5).consecutive_grasp);
    }
}
