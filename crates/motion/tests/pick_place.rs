//! Whole pick-and-place sequences on a table, with a post between pick and
//! place: every segment the simulator plans (approach, descend, lift,
//! transfer, lower, retreat) must succeed, chain onto the previous one and
//! stay clear of every obstacle at every interpolated step.
#![allow(clippy::unwrap_used)]

use glam::{DQuat, DVec3};
use pvla_motion::{IkTarget, MotionPlan, OrientedBox, PlanOptions, Planner, RobotModel};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SIMPLER_ENV_INITIAL: [f64; 6] = [-0.0184, 0.0399, 0.2224, -0.0046, 1.3652, 0.0015];

/// A table point at a distance from the base the arm reaches top-down.
fn table_point(rng: &mut ChaCha8Rng) -> DVec3 {
    let radius = rng.random_range(0.2..0.38);
    let angle = rng.random_range(-0.6..0.6);
    DVec3::new(radius * f64::cos(angle), radius * f64::sin(angle), 0.02)
}

fn run_sequence(model: &RobotModel, rng: &mut ChaCha8Rng) -> Vec<(String, MotionPlan)> {
    let table = OrientedBox::axis_aligned(
        "table",
        DVec3::new(0.3, 0.0, -0.02),
        DVec3::new(0.5, 0.6, 0.02),
    )
    .unwrap();
    loop {
        let pick = table_point(rng);
        let place = table_point(rng);
        if (pick - place).length() < 0.22 {
            continue;
        }
        let mid = 0.5 * (pick + place);
        // A 16 cm post between them: the transfer at 14 cm must go over it.
        let post = OrientedBox::new(
            "post",
            DVec3::new(mid.x, mid.y, 0.08),
            DVec3::new(0.02, 0.02, 0.08),
            DQuat::from_rotation_z(rng.random_range(0.0..1.5)),
        )
        .unwrap();
        let obstacles = vec![table.clone(), post];
        if model
            .min_obstacle_distance(&SIMPLER_ENV_INITIAL, &obstacles)
            .unwrap()
            < 0.02
        {
            continue;
        }
        let mut planner = Planner::new(model.clone(), PlanOptions::default()).unwrap();
        planner.set_obstacles(obstacles);
        let segments = [
            ("approach", false, IkTarget::top_down(pick + DVec3::Z * 0.1)),
            ("descend", true, IkTarget::top_down(pick)),
            ("lift", true, IkTarget::top_down(pick + DVec3::Z * 0.1)),
            (
                "transfer",
                false,
                IkTarget::top_down(place + DVec3::Z * 0.12),
            ),
            ("lower", true, IkTarget::top_down(place + DVec3::Z * 0.04)),
            ("retreat", true, IkTarget::top_down(place + DVec3::Z * 0.14)),
        ];
        let mut q = SIMPLER_ENV_INITIAL.to_vec();
        let mut plans = Vec::new();
        for (name, cartesian, target) in segments {
            let plan = if cartesian {
                planner.plan_cartesian(&q, &target)
            } else {
                planner.plan_to_pose(&q, &target)
            }
            .unwrap();
            assert!(
                plan.success(),
                "{name} from {q:?} to {target:?} with {:?}: {}",
                planner.obstacles(),
                plan.status
            );
            assert_eq!(
                plan.interpolated_plan[0], q,
                "{name} does not start where the last ended"
            );
            for row in &plan.interpolated_plan {
                assert!(
                    model
                        .min_obstacle_distance(row, planner.obstacles())
                        .unwrap()
                        >= 0.0
                );
            }
            let end = model
                .end_effector_pose(plan.final_configuration().unwrap())
                .unwrap();
            assert!((end.position - target.position).length() < 1e-3, "{name}");
            q = plan.final_configuration().unwrap().to_vec();
            plans.push((name.to_string(), plan));
        }
        return plans;
    }
}

#[test]
fn pick_and_place_sequences_around_a_post_succeed() {
    let model = RobotModel::wx250s();
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let mut optimised = 0;
    for _ in 0..20 {
        let plans = run_sequence(&model, &mut rng);
        optimised += plans
            .iter()
            .filter(|(_, p)| p.method == Some(pvla_motion::PlanMethod::TrajOpt))
            .count();
    }
    // The post must actually have been in the way some of the time.
    assert!(optimised > 0);
}
