//! One module per `pvla` subcommand.

pub mod check;
