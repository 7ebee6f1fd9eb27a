//! Collision-aware motion planning: start configuration -> goal pose.
//!
//! A [`Planner`] holds a robot model and the world (oriented boxes, like
//! cuRobo's `update_world`). A plan:
//!
//! 1. checks the start (joint limits, then penetration of any obstacle);
//! 2. solves IK for the goal (collision-aware, several distinct solutions,
//!    closest to the start first);
//! 3. takes the straight joint-space line when it keeps its clearance
//!    (the fast path), else optimises a trajectory of `waypoints` joint
//!    waypoints by SQP: each QP minimises acceleration and velocity
//!    (smoothness) subject to joint limits, per-segment velocity limits for
//!    the duration, a trust region, and the signed sphere-box distances at
//!    every waypoint and every segment midpoint linearised to
//!    `d + ∇d·Δq >= margin - s`, with elastic slacks `s >= 0` whose L1 penalty
//!    makes the SQP an exact-penalty method. Steps are accepted when the merit
//!    (smoothness + penalty on exact margin violations) decreases, otherwise
//!    the trust region shrinks. Seeds: the straight line, a path via a
//!    lifted midpoint, and a path via the model's retract configuration;
//! 4. interpolates densely (smoothstep time scaling, so the plan starts and
//!    ends at rest) and accepts the plan only if the exact sphere-box
//!    distance is non-negative at every interpolated step.
//!
//! [`Planner::plan_cartesian`] instead moves the end effector along a straight
//! line (descend onto an object, lift straight up).

use std::fmt;
use std::time::Instant;

use glam::DVec3;
use pvla_interface::{JointTrajectory, SceneBox};
use serde::{Deserialize, Serialize};

use crate::MotionError;
use crate::collision::{OrientedBox, close_pairs, min_distance};
use crate::ik::{self, IkOptions, IkTarget, OrientationTarget, joint_distance};
use crate::kinematics::Pose;
use crate::model::RobotModel;
use crate::qp::Qp;

/// The outcome of a plan, with cuRobo's status strings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum PlanStatus {
    #[serde(rename = "Success")]
    Success,
    #[serde(rename = "IK Fail")]
    IkFail,
    #[serde(rename = "TrajOpt Fail")]
    TrajOptFail,
    #[serde(rename = "Start state is colliding with world")]
    StartColliding,
    #[serde(rename = "Start state is out of joint limits")]
    StartOutOfJointLimits,
}

impl PlanStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            PlanStatus::Success => "Success",
            PlanStatus::IkFail => "IK Fail",
            PlanStatus::TrajOptFail => "TrajOpt Fail",
            PlanStatus::StartColliding => "Start state is colliding with world",
            PlanStatus::StartOutOfJointLimits => "Start state is out of joint limits",
        }
    }
}

impl fmt::Display for PlanStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How a successful plan was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanMethod {
    /// The straight joint-space line was already collision free.
    StraightLine,
    /// SQP trajectory optimisation.
    TrajOpt,
    /// Straight end-effector line (IK at every step).
    Cartesian,
}

/// A planned motion (cuRobo's `MotionGenResult` fields).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionPlan {
    pub status: PlanStatus,
    /// `None` unless `status` is `Success`.
    pub method: Option<PlanMethod>,
    pub joint_names: Vec<String>,
    /// Joint positions every `interpolation_dt` seconds, start and goal
    /// included; empty unless `status` is `Success`.
    pub interpolated_plan: Vec<Vec<f64>>,
    pub interpolation_dt: f64,
    /// Wall-clock seconds spent planning.
    pub solve_time: f64,
    /// Seconds the motion takes.
    pub motion_time: f64,
    /// Smallest exact sphere-obstacle distance along the plan (m); ∞ without
    /// obstacles or on failure.
    pub min_clearance: f64,
}

impl MotionPlan {
    pub fn success(&self) -> bool {
        self.status == PlanStatus::Success
    }

    /// The last configuration of a successful plan.
    pub fn final_configuration(&self) -> Option<&[f64]> {
        self.interpolated_plan.last().map(Vec::as_slice)
    }

    /// The plan as the executor boundary's trajectory type.
    pub fn to_joint_trajectory(&self) -> JointTrajectory {
        JointTrajectory {
            joint_names: self.joint_names.clone(),
            dt: self.interpolation_dt,
            positions: self.interpolated_plan.clone(),
        }
    }
}

/// Planner settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlanOptions {
    /// Joint waypoints of the optimised trajectory, start and goal included.
    pub waypoints: usize,
    /// Clearance the optimiser aims to keep from obstacles (m).
    pub collision_margin: f64,
    /// Time between rows of the interpolated plan (s).
    pub interpolation_dt: f64,
    /// Fraction of each joint's velocity limit the plan may use.
    pub velocity_scale: f64,
    /// Shortest motion (s).
    pub min_duration: f64,
    /// Least motion time (s), e.g. to move a grasped object gently; plans are
    /// always slow enough for the scaled velocity limits, so a shorter value
    /// is raised to what they need. `None`: as fast as the limits allow.
    pub duration: Option<f64>,
    pub max_sqp_iterations: usize,
    /// Distinct IK solutions to try as goals before giving up.
    pub ik_solutions: usize,
    pub ik: IkOptions,
    /// Weight of the acceleration (second difference) cost.
    pub acceleration_weight: f64,
    /// Weight of the velocity (first difference) cost.
    pub velocity_weight: f64,
    /// L1 penalty per metre of clearance below the margin.
    pub collision_penalty: f64,
    /// Height (m) of the lifted-midpoint seed above the higher of the start
    /// and goal end-effector positions.
    pub lift_height: f64,
    /// Step of a Cartesian line (m).
    pub cartesian_step: f64,
    /// End-effector speed on a Cartesian line (m/s).
    pub cartesian_speed: f64,
}

impl Default for PlanOptions {
    fn default() -> PlanOptions {
        PlanOptions {
            waypoints: 24,
            collision_margin: 0.01,
            interpolation_dt: 0.02,
            velocity_scale: 0.5,
            min_duration: 0.5,
            duration: None,
            max_sqp_iterations: 40,
            ik_solutions: 3,
            ik: IkOptions::default(),
            acceleration_weight: 1.0,
            velocity_weight: 0.1,
            collision_penalty: 1e3,
            lift_height: 0.12,
            cartesian_step: 0.005,
            cartesian_speed: 0.1,
        }
    }
}

impl PlanOptions {
    fn check(&self) -> Result<(), MotionError> {
        self.ik.check()?;
        let positive = |option: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(MotionError::InvalidOption {
                    option,
                    message: format!("{v} must be finite and positive"),
                })
            }
        };
        if self.waypoints < 3 {
            return Err(MotionError::InvalidOption {
                option: "waypoints",
                message: format!("{} must be at least 3", self.waypoints),
            });
        }
        if !(self.collision_margin.is_finite() && self.collision_margin >= 0.0) {
            return Err(MotionError::InvalidOption {
                option: "collision_margin",
                message: format!("{} must be finite and non-negative", self.collision_margin),
            });
        }
        positive("interpolation_dt", self.interpolation_dt)?;
        positive("velocity_scale", self.velocity_scale)?;
        positive("min_duration", self.min_duration)?;
        if let Some(duration) = self.duration {
            positive("duration", duration)?;
        }
        positive("collision_penalty", self.collision_penalty)?;
        positive("cartesian_step", self.cartesian_step)?;
        positive("cartesian_speed", self.cartesian_speed)?;
        positive("acceleration_weight", self.acceleration_weight)?;
        if !(self.velocity_weight.is_finite() && self.velocity_weight >= 0.0) {
            return Err(MotionError::InvalidOption {
                option: "velocity_weight",
                message: format!("{} must be finite and non-negative", self.velocity_weight),
            });
        }
        if self.velocity_scale > 1.0 {
            return Err(MotionError::InvalidOption {
                option: "velocity_scale",
                message: format!("{} must be at most 1", self.velocity_scale),
            });
        }
        Ok(())
    }
}

/// Peak of the smoothstep time scaling's speed relative to its mean.
const SMOOTHSTEP_PEAK: f64 = 1.5;

/// A robot, its world and its settings.
#[derive(Debug, Clone)]
pub struct Planner {
    model: RobotModel,
    obstacles: Vec<OrientedBox>,
    options: PlanOptions,
}

impl Planner {
    pub fn new(model: RobotModel, options: PlanOptions) -> Result<Planner, MotionError> {
        options.check()?;
        Ok(Planner {
            model,
            obstacles: Vec::new(),
            options,
        })
    }

    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    pub fn options(&self) -> &PlanOptions {
        &self.options
    }

    pub fn obstacles(&self) -> &[OrientedBox] {
        &self.obstacles
    }

    /// Replaces the world.
    pub fn set_obstacles(&mut self, obstacles: Vec<OrientedBox>) {
        self.obstacles = obstacles;
    }

    /// Replaces the world with the executor boundary's scene boxes.
    pub fn set_scene(&mut self, boxes: &[SceneBox]) -> Result<(), MotionError> {
        self.obstacles = boxes
            .iter()
            .map(OrientedBox::try_from)
            .collect::<Result<_, _>>()?;
        Ok(())
    }

    /// Plans from `start` to an end-effector target.
    pub fn plan_to_pose(
        &self,
        start: &[f64],
        target: &IkTarget,
    ) -> Result<MotionPlan, MotionError> {
        let clock = Instant::now();
        if let Some(status) = self.check_start(start)? {
            return Ok(self.failure(status, clock));
        }
        let ik_options = self.ik_options();
        // The solution nearest the start first; other IK branches only if
        // that goal cannot be connected, since collecting them costs restarts.
        let first = ik::solve(&self.model, target, start, &self.obstacles, &ik_options)?;
        let Some(first) = first.solution().map(|s| s.q.clone()) else {
            return Ok(self.failure(PlanStatus::IkFail, clock));
        };
        if let Some(plan) = self.connect(start, &first, clock) {
            return Ok(plan);
        }
        if self.options.ik_solutions > 1 {
            let (alternatives, _) = ik::solve_many(
                &self.model,
                target,
                start,
                &self.obstacles,
                &IkOptions {
                    seed: ik_options.seed.wrapping_add(1),
                    ..ik_options
                },
                self.options.ik_solutions,
            )?;
            for goal in alternatives {
                if joint_distance(&goal.q, &first) > 0.05
                    && let Some(plan) = self.connect(start, &goal.q, clock)
                {
                    return Ok(plan);
                }
            }
        }
        Ok(self.failure(PlanStatus::TrajOptFail, clock))
    }

    /// Plans from `start` to a goal configuration.
    pub fn plan_to_configuration(
        &self,
        start: &[f64],
        goal: &[f64],
    ) -> Result<MotionPlan, MotionError> {
        let clock = Instant::now();
        self.model.check_joints(goal, "goal configuration")?;
        if let Some(status) = self.check_start(start)? {
            return Ok(self.failure(status, clock));
        }
        // A goal outside the limits or inside an obstacle has no IK solution.
        let goal_fk = self.model.fk(goal);
        if self.model.limit_violation(goal, 1e-9).is_some()
            || min_distance(&self.model, &goal_fk, &self.obstacles) < 0.0
        {
            return Ok(self.failure(PlanStatus::IkFail, clock));
        }
        Ok(self
            .connect(start, goal, clock)
            .unwrap_or_else(|| self.failure(PlanStatus::TrajOptFail, clock)))
    }

    /// Moves the end effector on a straight line (position lerp, orientation
    /// slerp) from its pose at `start` to `target`: for descending onto an
    /// object and lifting straight up. IK runs at every `cartesian_step`,
    /// seeded from the previous step, so the joints move continuously.
    pub fn plan_cartesian(
        &self,
        start: &[f64],
        target: &IkTarget,
    ) -> Result<MotionPlan, MotionError> {
        let clock = Instant::now();
        if let Some(status) = self.check_start(start)? {
            return Ok(self.failure(status, clock));
        }
        let start_pose = Pose::from_affine(&self.model.fk(start).end_effector);
        let goal_orientation = match target.orientation {
            OrientationTarget::Free => start_pose.orientation,
            OrientationTarget::Exact(q) => q.normalize(),
            OrientationTarget::TopDownYaw(yaw) => OrientationTarget::top_down_orientation(yaw),
            OrientationTarget::TopDown => top_down_nearest(start_pose.orientation),
        };
        if !target.position.is_finite() {
            return Err(MotionError::NonFiniteInput {
                what: "Cartesian target position".to_string(),
                value: target.position.to_array().to_vec(),
            });
        }
        let distance = (target.position - start_pose.position).length();
        let angle = start_pose.orientation.angle_between(goal_orientation);
        let steps = ((distance / self.options.cartesian_step)
            .max(angle / 0.05)
            .ceil() as usize)
            .max(1);
        let step_options = IkOptions {
            restarts: 1,
            ..self.ik_options()
        };
        let mut path = vec![start.to_vec()];
        for i in 1..=steps {
            let s = i as f64 / steps as f64;
            let pose = Pose::new(
                start_pose.position.lerp(target.position, s),
                start_pose.orientation.slerp(goal_orientation, s),
            );
            let previous = path.last().expect("path starts with the start");
            let step_target = if target.orientation == OrientationTarget::Free {
                IkTarget {
                    position: pose.position,
                    orientation: OrientationTarget::Free,
                }
            } else {
                IkTarget::pose(pose)
            };
            let outcome = ik::solve(&self.model, &step_target, previous, &[], &step_options)?;
            let Some(solution) = outcome.solution() else {
                return Ok(self.failure(PlanStatus::IkFail, clock));
            };
            // A large jump means IK switched branch: the line is not followed.
            if joint_distance(previous, &solution.q) > 0.25 {
                return Ok(self.failure(PlanStatus::TrajOptFail, clock));
            }
            path.push(solution.q.clone());
        }
        let step_time = (distance / steps as f64) / self.options.cartesian_speed;
        let plan = self.timed_plan(&path, step_time * steps as f64);
        Ok(match plan {
            Some((rows, motion_time, clearance)) if clearance >= 0.0 => {
                self.success(PlanMethod::Cartesian, rows, motion_time, clearance, clock)
            }
            _ => self.failure(PlanStatus::TrajOptFail, clock),
        })
    }

    fn ik_options(&self) -> IkOptions {
        IkOptions {
            collision_margin: self.options.collision_margin,
            ..self.options.ik.clone()
        }
    }

    /// `Some(status)` when the start may not be planned from.
    fn check_start(&self, start: &[f64]) -> Result<Option<PlanStatus>, MotionError> {
        self.model.check_joints(start, "start configuration")?;
        if self.model.limit_violation(start, 1e-6).is_some() {
            return Ok(Some(PlanStatus::StartOutOfJointLimits));
        }
        let fk = self.model.fk(start);
        if min_distance(&self.model, &fk, &self.obstacles) < 0.0 {
            return Ok(Some(PlanStatus::StartColliding));
        }
        Ok(None)
    }

    fn failure(&self, status: PlanStatus, clock: Instant) -> MotionPlan {
        MotionPlan {
            status,
            method: None,
            joint_names: self.model.joint_names(),
            interpolated_plan: Vec::new(),
            interpolation_dt: self.options.interpolation_dt,
            solve_time: clock.elapsed().as_secs_f64(),
            motion_time: 0.0,
            min_clearance: f64::INFINITY,
        }
    }

    fn success(
        &self,
        method: PlanMethod,
        rows: Vec<Vec<f64>>,
        motion_time: f64,
        min_clearance: f64,
        clock: Instant,
    ) -> MotionPlan {
        MotionPlan {
            status: PlanStatus::Success,
            method: Some(method),
            joint_names: self.model.joint_names(),
            interpolated_plan: rows,
            interpolation_dt: self.options.interpolation_dt,
            solve_time: clock.elapsed().as_secs_f64(),
            motion_time,
            min_clearance,
        }
    }

    /// Joint-space connection from `start` to `goal`: the straight line if it
    /// keeps its clearance, else trajectory optimisation from each seed.
    fn connect(&self, start: &[f64], goal: &[f64], clock: Instant) -> Option<MotionPlan> {
        let k = self.options.waypoints;
        let straight = lerp_path(start, goal, k);
        let start_clearance = min_distance(&self.model, &self.model.fk(start), &self.obstacles);
        let goal_clearance = min_distance(&self.model, &self.model.fk(goal), &self.obstacles);
        let required = self
            .options
            .collision_margin
            .min(start_clearance)
            .min(goal_clearance);
        if let Some((rows, time, clearance)) = self.timed_plan(&straight, 0.0)
            && clearance >= required
        {
            return Some(self.success(PlanMethod::StraightLine, rows, time, clearance, clock));
        }
        for seed in self.seeds(start, goal, straight) {
            let Some(waypoints) = self.optimise(seed) else {
                continue;
            };
            if let Some((rows, time, clearance)) = self.timed_plan(&waypoints, 0.0)
                && clearance >= 0.0
            {
                return Some(self.success(PlanMethod::TrajOpt, rows, time, clearance, clock));
            }
        }
        None
    }

    /// Initial trajectories for the SQP: the straight line, via a lifted
    /// midpoint, via the retract configuration.
    fn seeds(&self, start: &[f64], goal: &[f64], straight: Vec<Vec<f64>>) -> Vec<Vec<Vec<f64>>> {
        let k = self.options.waypoints;
        let mut seeds = vec![straight];
        let p_start = self.model.fk(start).end_effector.translation;
        let p_goal = self.model.fk(goal).end_effector.translation;
        let lifted = IkTarget {
            position: DVec3::new(
                0.5 * (p_start.x + p_goal.x),
                0.5 * (p_start.y + p_goal.y),
                p_start.z.max(p_goal.z) + self.options.lift_height,
            ),
            orientation: OrientationTarget::Free,
        };
        let middle: Vec<f64> = start.iter().zip(goal).map(|(a, b)| 0.5 * (a + b)).collect();
        let via_options = IkOptions {
            restarts: 4,
            ..self.ik_options()
        };
        if let Ok(outcome) = ik::solve(&self.model, &lifted, &middle, &self.obstacles, &via_options)
            && let Some(via) = outcome.solution()
        {
            seeds.push(via_path(start, &via.q, goal, k));
        }
        seeds.push(via_path(start, &self.model.retract, goal, k));
        seeds
    }

    /// Per-joint largest change per waypoint segment for a motion of
    /// `duration` over `segments` segments.
    fn step_limits(&self, duration: f64, segments: usize) -> Vec<f64> {
        let dt = duration / segments as f64;
        self.model
            .joints
            .iter()
            .map(|j| j.velocity * self.options.velocity_scale * dt / SMOOTHSTEP_PEAK)
            .collect()
    }

    /// The shortest duration in which `path` (uniformly timed, smoothstep
    /// scaled) keeps every joint within its scaled velocity limit.
    fn min_duration(&self, path: &[Vec<f64>]) -> f64 {
        let segments = (path.len() - 1) as f64;
        let mut duration = self.options.min_duration;
        for pair in path.windows(2) {
            for (i, j) in self.model.joints.iter().enumerate() {
                let dq = (pair[1][i] - pair[0][i]).abs();
                duration = duration.max(
                    dq * segments * SMOOTHSTEP_PEAK / (j.velocity * self.options.velocity_scale),
                );
            }
        }
        duration
    }

    /// SQP on the interior waypoints of `seed`; `None` if the optimiser ends
    /// with a clearance violation at a waypoint or midpoint.
    fn optimise(&self, seed: Vec<Vec<f64>>) -> Option<Vec<Vec<f64>>> {
        let k = seed.len();
        // Room for the optimiser to lengthen the path around obstacles.
        let duration = (1.5 * self.min_duration(&seed)).max(self.options.duration.unwrap_or(0.0));
        let step_limits = self.step_limits(duration, k - 1);
        let mut path = seed;
        let mut merit = self.merit(&path);
        let mut radius = 0.3;
        for _ in 0..self.options.max_sqp_iterations {
            let Some(candidate) = self.sqp_step(&path, &step_limits, radius) else {
                radius *= 0.5;
                if radius < 1e-4 {
                    break;
                }
                continue;
            };
            let candidate_merit = self.merit(&candidate);
            if candidate_merit.total() < merit.total() - 1e-12 {
                let change = path
                    .iter()
                    .zip(&candidate)
                    .map(|(a, b)| joint_distance(a, b))
                    .fold(0.0, f64::max);
                path = candidate;
                merit = candidate_merit;
                radius = (radius * 1.5).min(0.5);
                if merit.violation == 0.0 && change < 1e-3 {
                    break;
                }
            } else {
                radius *= 0.5;
                if radius < 1e-4 {
                    break;
                }
            }
        }
        (self.clearance_at_samples(&path) >= 0.0).then_some(path)
    }

    fn merit(&self, path: &[Vec<f64>]) -> Merit {
        let smoothness = self.smoothness(path);
        let mut violation = 0.0;
        for q in sample_configurations(path) {
            let fk = self.model.fk(&q);
            for pair in close_pairs(
                &self.model,
                &fk,
                &self.obstacles,
                self.options.collision_margin,
            ) {
                violation += self.options.collision_margin - pair.distance;
            }
        }
        Merit {
            smoothness,
            violation,
            penalty: self.options.collision_penalty,
        }
    }

    fn smoothness(&self, path: &[Vec<f64>]) -> f64 {
        let mut cost = 0.0;
        for w in path.windows(3) {
            for ((a, b), c) in w[0].iter().zip(&w[1]).zip(&w[2]) {
                cost += self.options.acceleration_weight * (c - 2.0 * b + a).powi(2);
            }
        }
        for w in path.windows(2) {
            for (a, b) in w[0].iter().zip(&w[1]) {
                cost += self.options.velocity_weight * (b - a).powi(2);
            }
        }
        cost
    }

    /// Smallest exact clearance at the waypoints and segment midpoints.
    fn clearance_at_samples(&self, path: &[Vec<f64>]) -> f64 {
        sample_configurations(path)
            .iter()
            .map(|q| min_distance(&self.model, &self.model.fk(q), &self.obstacles))
            .fold(f64::INFINITY, f64::min)
    }

    /// One QP of the SQP: returns the new path.
    fn sqp_step(
        &self,
        path: &[Vec<f64>],
        step_limits: &[f64],
        radius: f64,
    ) -> Option<Vec<Vec<f64>>> {
        let n = self.model.dof();
        let k = path.len();
        let interior = k - 2;
        // Variable index of joint i at waypoint w (1..=interior); None for the fixed ends.
        let var = |w: usize, i: usize| -> Option<usize> {
            (w >= 1 && w <= interior).then(|| (w - 1) * n + i)
        };
        let activation = self.options.collision_margin + 0.04;
        // Linearised clearance rows: (coefficients over waypoint variables, constant).
        struct Row {
            coeffs: Vec<(usize, f64)>,
            bound: f64,
        }
        let mut rows = Vec::new();
        let mut add_rows = |q: &[f64], weights: &[(usize, f64)]| {
            let fk = self.model.fk(q);
            for pair in close_pairs(&self.model, &fk, &self.obstacles, activation) {
                let Some(link) = self.model.spheres[pair.sphere].joint else {
                    continue;
                };
                let grad: Vec<f64> = fk
                    .point_jacobian(&self.model, link, pair.center)
                    .iter()
                    .map(|c| pair.normal.dot(*c))
                    .collect();
                // d + Σ_w weight_w ∇d·(x_w - q_w) >= margin - s
                //   <=>  -Σ weight_w ∇d·x_w - s <= d - margin - Σ weight_w ∇d·q_w
                let mut coeffs = Vec::new();
                let mut bound = pair.distance - self.options.collision_margin;
                for &(w, weight) in weights {
                    for i in 0..n {
                        if let Some(v) = var(w, i) {
                            coeffs.push((v, -weight * grad[i]));
                            bound -= weight * grad[i] * path[w][i];
                        }
                    }
                }
                if !coeffs.is_empty() {
                    rows.push(Row { coeffs, bound });
                }
            }
        };
        for (w, q) in path.iter().enumerate().take(k - 1).skip(1) {
            add_rows(q, &[(w, 1.0)]);
        }
        for w in 0..k - 1 {
            let mid: Vec<f64> = path[w]
                .iter()
                .zip(&path[w + 1])
                .map(|(a, b)| 0.5 * (a + b))
                .collect();
            add_rows(&mid, &[(w, 0.5), (w + 1, 0.5)]);
        }

        let nx = interior * n;
        let mut qp = Qp::new(nx + rows.len());
        // Smoothness: w * (Σ c_v x_v + constant)² for each difference term.
        let add_square = |terms: &[(usize, f64)], weight: f64, i: usize, qp: &mut Qp| {
            let mut coeffs = Vec::new();
            let mut constant = 0.0;
            for &(w, c) in terms {
                match var(w, i) {
                    Some(v) => coeffs.push((v, c)),
                    None => constant += c * path[w][i],
                }
            }
            for (a, &(va, ca)) in coeffs.iter().enumerate() {
                // Each unordered pair once: the Hessian entry is 2·w·c_a·c_b.
                for &(vb, cb) in &coeffs[a..] {
                    qp.add_p(va, vb, 2.0 * weight * ca * cb);
                }
                qp.add_q(va, 2.0 * weight * ca * constant);
            }
        };
        for i in 0..n {
            for w in 1..k - 1 {
                add_square(
                    &[(w - 1, 1.0), (w, -2.0), (w + 1, 1.0)],
                    self.options.acceleration_weight,
                    i,
                    &mut qp,
                );
            }
            for w in 0..k - 1 {
                add_square(
                    &[(w, -1.0), (w + 1, 1.0)],
                    self.options.velocity_weight,
                    i,
                    &mut qp,
                );
            }
        }
        // Joint limits and the trust region, as bounds.
        for (w, q) in path.iter().enumerate().take(k - 1).skip(1) {
            for (i, (joint, value)) in self.model.joints.iter().zip(q).enumerate() {
                let v = var(w, i).expect("interior waypoint");
                qp.add_bounds(
                    v,
                    joint.lower.max(value - radius),
                    joint.upper.min(value + radius),
                );
            }
        }
        // Velocity limits between consecutive waypoints.
        for w in 0..k - 1 {
            for (i, &limit) in step_limits.iter().enumerate() {
                let mut coeffs = Vec::new();
                let mut constant = 0.0;
                for (ww, c) in [(w + 1, 1.0), (w, -1.0)] {
                    match var(ww, i) {
                        Some(v) => coeffs.push((v, c)),
                        None => constant += c * path[ww][i],
                    }
                }
                let negated: Vec<(usize, f64)> = coeffs.iter().map(|&(v, c)| (v, -c)).collect();
                qp.add_le(&coeffs, limit - constant);
                qp.add_le(&negated, limit + constant);
            }
        }
        for (r, row) in rows.iter().enumerate() {
            let slack = nx + r;
            let mut coeffs = row.coeffs.clone();
            coeffs.push((slack, -1.0));
            qp.add_le(&coeffs, row.bound);
            qp.add_le(&[(slack, -1.0)], 0.0);
            qp.add_q(slack, self.options.collision_penalty);
            // A tiny quadratic term keeps the slack block strictly convex.
            qp.add_p(slack, slack, 1e-6);
        }
        let x = qp.solve().ok()??;
        let mut next = path.to_vec();
        for w in 1..=interior {
            for i in 0..n {
                next[w][i] = x[(w - 1) * n + i];
            }
        }
        Some(next)
    }

    /// Dense, time-scaled rows for a waypoint path, the motion time and the
    /// smallest exact clearance along it. `path_time` is a lower bound on the
    /// duration (0 for none); `None` if the path leaves the joint limits.
    fn timed_plan(&self, path: &[Vec<f64>], path_time: f64) -> Option<(Vec<Vec<f64>>, f64, f64)> {
        let duration = self
            .min_duration(path)
            .max(path_time * SMOOTHSTEP_PEAK)
            .max(self.options.duration.unwrap_or(0.0));
        let dt = self.options.interpolation_dt;
        let steps = ((duration / dt).ceil() as usize).max(1);
        let motion_time = steps as f64 * dt;
        let segments = (path.len() - 1) as f64;
        let mut rows = Vec::with_capacity(steps + 1);
        let mut clearance = f64::INFINITY;
        for s in 0..=steps {
            let tau = s as f64 / steps as f64;
            let u = (3.0 * tau * tau - 2.0 * tau * tau * tau) * segments;
            let w = (u.floor() as usize).min(path.len() - 2);
            let f = u - w as f64;
            let q: Vec<f64> = path[w]
                .iter()
                .zip(&path[w + 1])
                .map(|(a, b)| a + f * (b - a))
                .collect();
            if self.model.limit_violation(&q, 1e-6).is_some() {
                return None;
            }
            clearance = clearance.min(min_distance(
                &self.model,
                &self.model.fk(&q),
                &self.obstacles,
            ));
            rows.push(q);
        }
        Some((rows, motion_time, clearance))
    }
}

/// Smoothness plus the L1 penalty on margin violations.
struct Merit {
    smoothness: f64,
    violation: f64,
    penalty: f64,
}

impl Merit {
    fn total(&self) -> f64 {
        self.smoothness + self.penalty * self.violation
    }
}

/// The waypoints and the midpoints of every segment, where clearance is
/// constrained.
fn sample_configurations(path: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let mut samples = path.to_vec();
    for w in path.windows(2) {
        samples.push(w[0].iter().zip(&w[1]).map(|(a, b)| 0.5 * (a + b)).collect());
    }
    samples
}

fn lerp_path(a: &[f64], b: &[f64], k: usize) -> Vec<Vec<f64>> {
    (0..k)
        .map(|w| {
            let s = w as f64 / (k - 1) as f64;
            a.iter().zip(b).map(|(x, y)| x + s * (y - x)).collect()
        })
        .collect()
}

/// `k` waypoints from `a` through `via` to `b`, split by joint-space length.
fn via_path(a: &[f64], via: &[f64], b: &[f64], k: usize) -> Vec<Vec<f64>> {
    let first = joint_distance(a, via);
    let second = joint_distance(via, b);
    let total = (first + second).max(1e-12);
    (0..k)
        .map(|w| {
            let s = w as f64 / (k - 1) as f64 * total;
            if s <= first {
                let f = if first > 0.0 { s / first } else { 1.0 };
                a.iter().zip(via).map(|(x, y)| x + f * (y - x)).collect()
            } else {
                let f = (s - first) / second.max(1e-12);
                via.iter().zip(b).map(|(x, y)| x + f * (y - x)).collect()
            }
        })
        .collect()
}

/// The top-down orientation (tool x down) closest to `current`, keeping its
/// yaw: the yaw of the tool z-axis projected on the horizontal plane.
fn top_down_nearest(current: glam::DQuat) -> glam::DQuat {
    let z = current * DVec3::Z;
    let y = current * DVec3::Y;
    let yaw = if z.truncate().length() > 1e-6 {
        z.y.atan2(z.x)
    } else {
        // Tool z vertical: use the tool y-axis, which is (-sin, cos) of the yaw.
        (-y.x).atan2(y.y)
    };
    OrientationTarget::top_down_orientation(yaw)
}
