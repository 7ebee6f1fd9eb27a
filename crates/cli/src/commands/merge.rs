//! `pvla merge DIR... --out OUT`: the shard directories of one run
//! (`pvla run --shard I/N`) joined into one run directory, with the
//! whole run's table.

use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The shard directories, `0/N` to `N-1/N` of one run, in any order.
    #[arg(required = true)]
    pub shards: Vec<PathBuf>,
    /// Where the merged run goes (`episodes.jsonl`, `run.json`,
    /// `summary.json`); it must not hold a run yet.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: Args) -> ExitCode {
    match pvla_runner::merge_shards(&args.shards, &args.out) {
        Ok(summary) => {
            print!("{summary}");
            println!(
                "merged {} shards: records {}, summary {}",
                args.shards.len(),
                args.out.join("episodes.jsonl").display(),
                args.out.join("summary.json").display()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("pvla merge: {e}");
            ExitCode::FAILURE
        }
    }
}
