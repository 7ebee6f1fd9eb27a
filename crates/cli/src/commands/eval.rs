//! `pvla eval <eval.toml>`: score typed heads and the text baseline on a data set.

use std::path::PathBuf;
use std::process::ExitCode;

use pvla_training::eval::EvalConfig;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The evaluation configuration (see the `pvla_training::eval` docs).
    pub config: PathBuf,
}

pub fn run(args: Args) -> ExitCode {
    match EvalConfig::load(&args.config).and_then(|c| c.run(&candle_core::Device::Cpu)) {
        Ok(report) => {
            print!("{report}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("pvla eval: {e}");
            ExitCode::FAILURE
        }
    }
}
