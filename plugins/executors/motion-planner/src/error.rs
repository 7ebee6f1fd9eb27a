//! The crate's one error type: what can go wrong between the planner
//! executor and its planner. Planning *outcomes* ("IK Fail", a colliding
//! start) are not errors but [`crate::planner::PlanResult`] statuses.

use std::time::Duration;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum PlannerError {
    /// The planner refused malformed input (a joint it does not have, a
    /// NaN, a box with negative extents).
    #[error("planner `{planner}` refused the request: {message}")]
    InvalidRequest { planner: String, message: String },
    /// The planner's answer breaks the protocol (a success without a
    /// trajectory, rows of the wrong length, an unknown message).
    #[error("planner `{planner}` answered against the protocol: {message}")]
    InvalidReply { planner: String, message: String },
    /// No answer: the planner process is gone, not up yet, or hung.
    #[error("planner unreachable: `{key}` gave no reply within {timeout:?} ({message})")]
    Unreachable {
        key: String,
        timeout: Duration,
        message: String,
    },
    /// The planner answered with an error of its own.
    #[error("planner on `{key}` failed: {message}")]
    Remote { key: String, message: String },
    /// The transport could not be opened or used.
    #[error("planner transport for `{key}`: {message}")]
    Transport { key: String, message: String },
    #[error("invalid planner config: {0}")]
    InvalidConfig(String),
}
