//! One module per `pvla` subcommand.

pub mod check;
pub mod dataset;
pub mod eval;
pub mod plugin;
pub mod plugins;
pub mod robot;
pub mod run;
pub mod serve;
pub mod sim;
pub mod train;
