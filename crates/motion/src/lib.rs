//! Robot kinematic models, inverse kinematics and collision-aware trajectory
//! optimisation for Pointing-VLA's executors.
//!
//! A robot is data ([`RobotDescription`], TOML or JSON); [`RobotModel`] gives
//! forward kinematics and the geometric Jacobian; [`ik`] solves inverse
//! kinematics as a sequence of QPs with clarabel; [`plan`] optimises
//! collision-free joint trajectories (SQP with clarabel) and reports cuRobo's
//! statuses.

pub mod collision;
mod error;
pub mod ik;
pub mod kinematics;
pub mod model;
pub mod plan;
mod qp;

pub use collision::OrientedBox;
pub use error::MotionError;
pub use ik::{IkFailure, IkOptions, IkOutcome, IkSolution, IkTarget, OrientationTarget};
pub use kinematics::{ForwardKinematics, Jacobian, Pose};
pub use plan::{MotionPlan, PlanMethod, PlanOptions, PlanStatus, Planner};
pub use model::{JointType, RobotDescription, RobotModel, WX250S_TOML};
