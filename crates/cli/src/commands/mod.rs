//! One module per `pvla` subcommand.

pub mod check;
pub mod dataset;
#[cfg(feature = "training")]
pub mod eval;
pub mod merge;
pub mod plugin;
pub mod plugins;
pub mod robot;
pub mod run;
pub mod serve;
pub mod sim;
#[cfg(feature = "training")]
pub mod train;
