//! One module per `pvla` subcommand.

pub mod check;
pub mod eval;
pub mod train;
