//! The crate's one error type: bad robot descriptions and bad planning input.
//!
//! Planning *outcomes* (an unreachable goal, a colliding start) are not errors:
//! they are [`crate::PlanStatus`] values, because a caller reacts to them as
//! results. Errors are for input that is malformed and names what was wrong.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum MotionError {
    #[error("robot description {source_name}: {message}")]
    Parse {
        source_name: String,
        message: String,
    },
    #[error("robot description: joint `{joint}`: {field} is not finite ({value})")]
    NonFinite {
        joint: String,
        field: &'static str,
        value: f64,
    },
    #[error("robot description: joint `{joint}`: axis {axis:?} has zero length")]
    ZeroAxis { joint: String, axis: [f64; 3] },
    #[error(
        "robot description: joint `{joint}`: parent link `{parent}` is unknown (expected `{expected}`, the previous link of the chain)"
    )]
    UnknownParent {
        joint: String,
        parent: String,
        expected: String,
    },
    #[error("robot description: joint `{joint}`: lower limit {lower} is above upper limit {upper}")]
    InvalidLimits {
        joint: String,
        lower: f64,
        upper: f64,
    },
    #[error("robot description: joint `{joint}`: velocity limit {velocity} must be positive")]
    InvalidVelocity { joint: String, velocity: f64 },
    #[error("robot description: joint name `{joint}` appears twice")]
    DuplicateJoint { joint: String },
    #[error("robot description: link `{link}` is the child of two joints")]
    DuplicateLink { link: String },
    #[error("robot description: the chain has no joints")]
    NoJoints,
    #[error("robot description: {owner}: {message}")]
    InvalidEntry { owner: String, message: String },
    #[error("joint vector has {got} values, the robot `{robot}` has {expected} joints")]
    DimensionMismatch {
        robot: String,
        expected: usize,
        got: usize,
    },
    #[error("{what} is not finite: {value:?}")]
    NonFiniteInput { what: String, value: Vec<f64> },
    #[error("obstacle `{name}`: {message}")]
    InvalidObstacle { name: String, message: String },
    #[error("invalid planner option {option}: {message}")]
    InvalidOption {
        option: &'static str,
        message: String,
    },
    #[error("quadratic program could not be set up: {0}")]
    Solver(String),
}
