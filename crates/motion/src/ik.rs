//! Inverse kinematics as a sequence of QPs (clarabel).
//!
//! Each iteration linearises the tasks at the current configuration q and
//! solves for a step dq:
//!
//! ```text
//! min  w_p² |J_p dq - e_p|² + w_o² |P (J_o dq - e_o)|² + λ |dq|²
//! s.t. lower - q <= dq <= upper - q,   |dq_i| <= max_step,
//!      d_k(q) + ∇d_k · dq >= margin - s_k,  s_k >= 0   (each close sphere-box pair)
//! ```
//!
//! The damping λ adapts Levenberg-Marquardt style: an accepted step (lower
//! task error) halves it, a rejected one multiplies it by ten. Collision rows
//! are elastic (slack s_k with a linear penalty) so a seed that starts inside
//! an obstacle still gets a step out; the final answer is accepted only if the
//! exact distances are non-negative. Restarts run from the caller's seed, the
//! model's retract configuration, then seeded random configurations, each for
//! a bounded number of iterations, so an unreachable target fails quickly.

use glam::{DQuat, DVec3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::MotionError;
use crate::collision::{OrientedBox, close_pairs, min_distance};
use crate::kinematics::{ForwardKinematics, Pose};
use crate::model::{JointType, RobotModel};
use crate::qp::Qp;

/// What the end effector's orientation must be.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "value")]
pub enum OrientationTarget {
    /// Position only.
    Free,
    /// A full orientation (base frame).
    Exact(DQuat),
    /// Top-down grasp: the tool x-axis points straight down (-z), the yaw about
    /// the vertical is free.
    TopDown,
    /// Top-down grasp with a given yaw (radians): orientation Rz(yaw)·Ry(π/2),
    /// so at yaw 0 the tool z-axis points along +x of the base.
    TopDownYaw(f64),
}

impl OrientationTarget {
    /// The orientation a top-down grasp with `yaw` has.
    pub fn top_down_orientation(yaw: f64) -> DQuat {
        DQuat::from_rotation_z(yaw) * DQuat::from_rotation_y(std::f64::consts::FRAC_PI_2)
    }
}

/// A Cartesian goal for the end effector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IkTarget {
    pub position: DVec3,
    pub orientation: OrientationTarget,
}

impl IkTarget {
    pub fn pose(pose: Pose) -> IkTarget {
        IkTarget {
            position: pose.position,
            orientation: OrientationTarget::Exact(pose.orientation),
        }
    }

    pub fn top_down(position: DVec3) -> IkTarget {
        IkTarget {
            position,
            orientation: OrientationTarget::TopDown,
        }
    }

    pub fn top_down_yaw(position: DVec3, yaw: f64) -> IkTarget {
        IkTarget {
            position,
            orientation: OrientationTarget::TopDownYaw(yaw),
        }
    }

    fn check(&self) -> Result<(), MotionError> {
        let orientation_ok = match self.orientation {
            OrientationTarget::Free | OrientationTarget::TopDown => true,
            OrientationTarget::Exact(q) => q.is_finite() && q.length() > 1e-9,
            OrientationTarget::TopDownYaw(yaw) => yaw.is_finite(),
        };
        if !self.position.is_finite() || !orientation_ok {
            return Err(MotionError::NonFiniteInput {
                what: format!("IK target {self:?}"),
                value: self.position.to_array().to_vec(),
            });
        }
        Ok(())
    }
}

/// IK weights, tolerances and budgets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct IkOptions {
    pub position_weight: f64,
    pub orientation_weight: f64,
    /// Initial damping λ.
    pub damping: f64,
    /// Largest change of any joint in one iteration, rad or m.
    pub max_step: f64,
    pub max_iterations: usize,
    /// Number of starts, the caller's seed and the retract configuration included.
    pub restarts: usize,
    /// Converged when the position error is below this (m)...
    pub position_tolerance: f64,
    /// ...and the orientation error below this (rad).
    pub orientation_tolerance: f64,
    /// Distance the solution keeps from obstacles (m); solutions closer than
    /// this but not penetrating are still accepted.
    pub collision_margin: f64,
    /// Seed of the random restarts.
    pub seed: u64,
}

impl Default for IkOptions {
    fn default() -> IkOptions {
        IkOptions {
            position_weight: 1.0,
            orientation_weight: 0.3,
            damping: 1e-4,
            max_step: 0.4,
            max_iterations: 100,
            restarts: 64,
            position_tolerance: 1e-4,
            orientation_tolerance: 1e-3,
            collision_margin: 0.005,
            seed: 0x5eed,
        }
    }
}

impl IkOptions {
    pub(crate) fn check(&self) -> Result<(), MotionError> {
        let values = [
            ("position_weight", self.position_weight),
            ("orientation_weight", self.orientation_weight),
            ("damping", self.damping),
            ("max_step", self.max_step),
            ("position_tolerance", self.position_tolerance),
            ("orientation_tolerance", self.orientation_tolerance),
        ];
        for (option, value) in values {
            if !(value.is_finite() && value > 0.0) {
                return Err(MotionError::InvalidOption {
                    option,
                    message: format!("{value} must be finite and positive"),
                });
            }
        }
        if !(self.collision_margin.is_finite() && self.collision_margin >= 0.0) {
            return Err(MotionError::InvalidOption {
                option: "collision_margin",
                message: format!("{} must be finite and non-negative", self.collision_margin),
            });
        }
        if self.restarts == 0 || self.max_iterations == 0 {
            return Err(MotionError::InvalidOption {
                option: "restarts / max_iterations",
                message: format!(
                    "{} restarts x {} iterations: both must be at least 1",
                    self.restarts, self.max_iterations
                ),
            });
        }
        Ok(())
    }
}

/// A configuration that reaches the target.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    pub q: Vec<f64>,
    pub position_error: f64,
    pub orientation_error: f64,
    /// Smallest exact sphere-obstacle distance at `q` (∞ without obstacles).
    pub min_obstacle_distance: f64,
    /// Which start produced it (0 = the caller's seed).
    pub start: usize,
    pub iterations: usize,
}

/// Why no start reached the target.
#[derive(Debug, Clone, PartialEq)]
pub struct IkFailure {
    /// The target is farther from the base than the chain can reach.
    pub beyond_reach: bool,
    pub starts_tried: usize,
    pub iterations: usize,
    /// Starts that converged to a configuration penetrating an obstacle.
    pub in_collision: usize,
    /// The best errors any start reached.
    pub best_position_error: f64,
    pub best_orientation_error: f64,
}

/// The result of an IK solve.
#[derive(Debug, Clone, PartialEq)]
pub enum IkOutcome {
    Solved(IkSolution),
    Failed(IkFailure),
}

impl IkOutcome {
    pub fn solution(&self) -> Option<&IkSolution> {
        match self {
            IkOutcome::Solved(s) => Some(s),
            IkOutcome::Failed(_) => None,
        }
    }
}

/// Solves IK for `target`, starting from `seed` (then restarts).
pub fn solve(
    model: &RobotModel,
    target: &IkTarget,
    seed: &[f64],
    obstacles: &[OrientedBox],
    options: &IkOptions,
) -> Result<IkOutcome, MotionError> {
    let (solutions, failure) = solve_many(model, target, seed, obstacles, options, 1)?;
    Ok(match solutions.into_iter().next() {
        Some(solution) => IkOutcome::Solved(solution),
        None => IkOutcome::Failed(failure),
    })
}

/// Collects up to `wanted` distinct solutions (joint distance > 0.05 rad apart),
/// ordered by how far they are from `seed`, with the statistics of the search
/// (what a failure reports when the list is empty).
pub(crate) fn solve_many(
    model: &RobotModel,
    target: &IkTarget,
    seed: &[f64],
    obstacles: &[OrientedBox],
    options: &IkOptions,
    wanted: usize,
) -> Result<(Vec<IkSolution>, IkFailure), MotionError> {
    model.check_joints(seed, "IK seed")?;
    target.check()?;
    options.check()?;
    let mut failure = IkFailure {
        beyond_reach: false,
        starts_tried: 0,
        iterations: 0,
        in_collision: 0,
        best_position_error: f64::INFINITY,
        best_orientation_error: f64::INFINITY,
    };
    let reach = reach_bound(model);
    if target.position.length() > reach {
        failure.beyond_reach = true;
        failure.best_position_error = target.position.length() - reach;
        return Ok((Vec::new(), failure));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut solutions: Vec<IkSolution> = Vec::new();
    for start in 0..options.restarts {
        let mut q0 = match start {
            0 => seed.to_vec(),
            1 => model.retract.clone(),
            _ => model.random_configuration(&mut rng),
        };
        model.clamp(&mut q0);
        let run = descend(model, target, q0, obstacles, options);
        failure.starts_tried += 1;
        failure.iterations += run.iterations;
        failure.best_position_error = failure.best_position_error.min(run.position_error);
        failure.best_orientation_error = failure.best_orientation_error.min(run.orientation_error);
        let converged = run.position_error <= options.position_tolerance
            && run.orientation_error <= options.orientation_tolerance;
        if !converged {
            continue;
        }
        let fk = model.fk(&run.q);
        let clearance = min_distance(model, &fk, obstacles);
        if clearance < 0.0 {
            failure.in_collision += 1;
            continue;
        }
        let distinct = solutions
            .iter()
            .all(|s| joint_distance(&s.q, &run.q) > 0.05);
        if distinct {
            solutions.push(IkSolution {
                q: run.q,
                position_error: run.position_error,
                orientation_error: run.orientation_error,
                min_obstacle_distance: clearance,
                start,
                iterations: run.iterations,
            });
            if solutions.len() >= wanted {
                break;
            }
        }
    }
    solutions.sort_by(|a, b| joint_distance(&a.q, seed).total_cmp(&joint_distance(&b.q, seed)));
    Ok((solutions, failure))
}

/// Largest joint-wise difference.
pub(crate) fn joint_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// No configuration puts the end effector farther from the base origin than
/// the sum of all fixed offsets plus the prismatic travel (triangle inequality).
fn reach_bound(model: &RobotModel) -> f64 {
    let mut bound = model.end_effector_offset.translation.length();
    for j in &model.joints {
        bound += j.origin.translation.length();
        if j.joint_type == JointType::Prismatic {
            bound += j.lower.abs().max(j.upper.abs());
        }
    }
    bound
}

struct Run {
    q: Vec<f64>,
    position_error: f64,
    orientation_error: f64,
    iterations: usize,
}

/// Task residuals at one configuration.
struct Residual {
    position: DVec3,
    /// Whether the target constrains the orientation at all.
    orientation_task: bool,
    /// Rotation (axis * angle, base frame) that would correct the orientation.
    rotation: DVec3,
    angle: f64,
    /// For the top-down axis task, the tool axis whose rotation is free.
    free_axis: Option<DVec3>,
}

fn residual(fk: &ForwardKinematics, target: &IkTarget) -> Residual {
    let position = target.position - fk.end_effector.translation;
    let current = Pose::from_affine(&fk.end_effector).orientation;
    let exact = |goal: DQuat| {
        let mut delta = goal * current.inverse();
        if delta.w < 0.0 {
            delta = -delta;
        }
        let rotation = delta.to_scaled_axis();
        Residual {
            position,
            orientation_task: true,
            rotation,
            angle: rotation.length(),
            free_axis: None,
        }
    };
    match target.orientation {
        OrientationTarget::Free => Residual {
            position,
            orientation_task: false,
            rotation: DVec3::ZERO,
            angle: 0.0,
            free_axis: None,
        },
        OrientationTarget::Exact(goal) => exact(goal.normalize()),
        OrientationTarget::TopDownYaw(yaw) => exact(OrientationTarget::top_down_orientation(yaw)),
        OrientationTarget::TopDown => {
            let tool_x = fk.end_effector.matrix3.x_axis.normalize();
            let down = DVec3::NEG_Z;
            let angle = tool_x.dot(down).clamp(-1.0, 1.0).acos();
            let axis = tool_x.cross(down);
            // Antiparallel: any horizontal axis turns the tool down.
            let axis = if axis.length() < 1e-9 {
                tool_x.any_orthonormal_vector()
            } else {
                axis.normalize()
            };
            Residual {
                position,
                orientation_task: true,
                rotation: axis * angle,
                angle,
                free_axis: Some(tool_x),
            }
        }
    }
}

fn task_cost(r: &Residual, options: &IkOptions) -> f64 {
    options.position_weight.powi(2) * r.position.length_squared()
        + options.orientation_weight.powi(2) * r.angle * r.angle
}

fn descend(
    model: &RobotModel,
    target: &IkTarget,
    mut q: Vec<f64>,
    obstacles: &[OrientedBox],
    options: &IkOptions,
) -> Run {
    let mut fk = model.fk(&q);
    let mut r = residual(&fk, target);
    let mut cost = task_cost(&r, options);
    let mut damping = options.damping;
    let mut iterations = 0;
    while iterations < options.max_iterations {
        if r.position.length() <= options.position_tolerance
            && r.angle <= options.orientation_tolerance
        {
            break;
        }
        iterations += 1;
        let Some(dq) = ik_step(model, &q, &fk, &r, obstacles, options, damping) else {
            damping *= 10.0;
            continue;
        };
        let mut candidate: Vec<f64> = q.iter().zip(&dq).map(|(a, d)| a + d).collect();
        model.clamp(&mut candidate);
        let candidate_fk = model.fk(&candidate);
        let candidate_r = residual(&candidate_fk, target);
        let candidate_cost = task_cost(&candidate_r, options);
        if candidate_cost < cost {
            q = candidate;
            fk = candidate_fk;
            r = candidate_r;
            cost = candidate_cost;
            damping = (damping * 0.5).max(1e-9);
        } else {
            damping *= 10.0;
            if damping > 1e6 {
                break;
            }
        }
    }
    Run {
        q,
        position_error: r.position.length(),
        orientation_error: r.angle,
        iterations,
    }
}

fn ik_step(
    model: &RobotModel,
    q: &[f64],
    fk: &ForwardKinematics,
    r: &Residual,
    obstacles: &[OrientedBox],
    options: &IkOptions,
    damping: f64,
) -> Option<Vec<f64>> {
    let n = model.dof();
    let jac = fk.end_effector_jacobian(model);
    // Task rows: (row vector over joints, target value, weight²).
    let mut rows: Vec<(Vec<f64>, f64, f64)> = Vec::with_capacity(6);
    let wp2 = options.position_weight.powi(2);
    let wo2 = options.orientation_weight.powi(2);
    for axis in 0..3 {
        rows.push((
            jac.linear.iter().map(|c| c[axis]).collect(),
            r.position[axis],
            wp2,
        ));
    }
    if r.orientation_task {
        // Project out rotation about the free tool axis (top-down task).
        let project = |v: DVec3| match r.free_axis {
            Some(a) => v - a * a.dot(v),
            None => v,
        };
        let projected: Vec<DVec3> = jac.angular.iter().map(|&c| project(c)).collect();
        for axis in 0..3 {
            rows.push((
                projected.iter().map(|c| c[axis]).collect(),
                r.rotation[axis],
                wo2,
            ));
        }
    }

    let pairs = close_pairs(model, fk, obstacles, options.collision_margin + 0.03);
    let mut qp = Qp::new(n + pairs.len());
    for i in 0..n {
        qp.add_p(i, i, 2.0 * damping);
        for j in i..n {
            let h: f64 = rows.iter().map(|(row, _, w)| w * row[i] * row[j]).sum();
            qp.add_p(i, j, 2.0 * h);
        }
        let g: f64 = rows.iter().map(|(row, e, w)| w * row[i] * e).sum();
        qp.add_q(i, -2.0 * g);
        let joint = &model.joints[i];
        let lower = (joint.lower - q[i]).max(-options.max_step).min(0.0);
        let upper = (joint.upper - q[i]).min(options.max_step).max(0.0);
        qp.add_bounds(i, lower, upper);
    }
    let spheres = &model.spheres;
    for (k, pair) in pairs.iter().enumerate() {
        let slack = n + k;
        let link = spheres[pair.sphere].joint;
        let mut coeffs: Vec<(usize, f64)> = match link {
            Some(link) => fk
                .point_jacobian(model, link, pair.center)
                .iter()
                .enumerate()
                .map(|(j, col)| (j, -pair.normal.dot(*col)))
                .collect(),
            None => Vec::new(),
        };
        coeffs.push((slack, -1.0));
        // -∇d·dq - s <= d - margin
        qp.add_le(&coeffs, pair.distance - options.collision_margin);
        qp.add_le(&[(slack, -1.0)], 0.0);
        qp.add_q(slack, 10.0);
    }
    let x = qp.solve().ok()??;
    Some(x[..n].to_vec())
}
