//! One module per `pvla` subcommand.

pub mod check;
pub mod dataset;
pub mod sim;
