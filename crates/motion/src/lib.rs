//! Robot kinematic models, inverse kinematics and collision-aware trajectory
//! optimisation for Pointing-VLA's executors.
//!
//! A robot is data ([`RobotDescription`], TOML or JSON); [`RobotModel`] gives
//! forward kinematics and the geometric Jacobian; [`ik`] solves inverse
//! kinematics as a sequence of QPs with clarabel; [`plan`] optimises
//! collision-free joint trajectories (SQP with clarabel) and reports cuRobo's
//! statuses.
//!
//! ```
//! use glam::DVec3;
//! use pvla_motion::{IkTarget, OrientedBox, PlanOptions, PlanStatus, Planner, RobotModel};
//!
//! let model = RobotModel::wx250s();
//! let ee = model.end_effector_pose(&[0.0; 6])?.position;
//! assert!((ee - DVec3::new(0.45833, 0.0, 0.36065)).length() < 1e-4);
//!
//! let mut planner = Planner::new(model, PlanOptions::default())?;
//! let table = OrientedBox::axis_aligned(
//!     "table",
//!     DVec3::new(0.3, 0.0, -0.02),
//!     DVec3::new(0.4, 0.5, 0.02),
//! )?;
//! planner.set_obstacles(vec![table]);
//! let start = [-0.0184, 0.0399, 0.2224, -0.0046, 1.3652, 0.0015];
//! let above = planner.plan_to_pose(&start, &IkTarget::top_down(DVec3::new(0.3, 0.1, 0.12)))?;
//! assert_eq!(above.status, PlanStatus::Success);
//! let q_above = above.final_configuration().unwrap();
//! let descend = planner.plan_cartesian(q_above, &IkTarget::top_down(DVec3::new(0.3, 0.1, 0.02)))?;
//! assert_eq!(descend.status.to_string(), "Success");
//! # Ok::<(), pvla_motion::MotionError>(())
//! ```

pub mod collision;
mod error;
pub mod export;
pub mod ik;
pub mod kinematics;
pub mod model;
pub mod plan;
mod qp;

pub use collision::OrientedBox;
pub use error::MotionError;
pub use ik::{IkFailure, IkOptions, IkOutcome, IkSolution, IkTarget, OrientationTarget};
pub use kinematics::{ForwardKinematics, Jacobian, Pose};
pub use model::{JointType, RobotDescription, RobotModel, WX250S_TOML};
pub use plan::{MotionPlan, PlanMethod, PlanOptions, PlanStatus, Planner};
