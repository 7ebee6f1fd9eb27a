//! `pvla check <pipeline.toml>`.

use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline file to validate.
    pub pipeline: PathBuf,
}

pub fn run(args: Args) -> ExitCode {
    eprintln!(
        "pvla check: pipeline validation is not built yet ({})",
        args.pipeline.display()
    );
    ExitCode::FAILURE
}
