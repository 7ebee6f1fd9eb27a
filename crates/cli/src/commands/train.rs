//! `pvla train <train.toml>`: run the grounding stage schedule.

use std::path::PathBuf;
use std::process::ExitCode;

use pvla_training::train::{TrainConfig, Trainer};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The training configuration (see the `pvla_training::train` docs).
    pub config: PathBuf,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Stop after this many optimizer steps (with a checkpoint); rerun with
    /// `resume = true` to continue exactly where it stopped.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_steps: Option<u64>,
}

pub fn run(args: Args) -> ExitCode {
    let result = TrainConfig::load(&args.config).and_then(|cfg| {
        let out = cfg.out.clone();
        let mut trainer = Trainer::new(cfg, &candle_core::Device::Cpu)?;
        for (group, n) in trainer.model().parameter_counts() {
            eprintln!("{group:>18}: {n} parameters");
        }
        let summary = trainer.run_limited(!args.quiet, args.max_steps.map(|n| n as usize))?;
        Ok((out, summary))
    });
    match result {
        Ok((out, summary)) => {
            for (stage, loss) in &summary.final_loss {
                println!("{stage}: final loss {loss:.5}");
            }
            println!("{:.1} samples/s", summary.samples_per_second);
            if let Some(rep) = &summary.last_eval {
                print!("{rep}");
            }
            println!("checkpoint: {}", out.join("checkpoint").display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("pvla train: {e}");
            ExitCode::FAILURE
        }
    }
}
