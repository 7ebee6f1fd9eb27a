//! One module per `pvla` subcommand.

pub mod check;
pub mod plugin;
pub mod plugins;
pub mod serve_executor;
