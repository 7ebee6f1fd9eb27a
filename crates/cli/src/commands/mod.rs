//! One module per `pvla` subcommand.

pub mod check;
pub mod eval;
pub mod plugin;
pub mod plugins;
pub mod train;
