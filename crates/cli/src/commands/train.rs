//! `pvla train <train.toml>`: run the grounding stage schedule.

use std::path::PathBuf;
use std::process::ExitCode;

use pvla_training::train::{Progress, TrainConfig, Trainer};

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
        let stages: Vec<String> = cfg.stages.iter().map(|s| s.name.clone()).collect();
        let mut trainer = Trainer::new(cfg, &candle_core::Device::Cpu)?;
        for (group, n) in trainer.model().parameter_counts() {
            eprintln!("{group:>18}: {n} parameters");
        }
        for (i, name) in stages.iter().enumerate() {
            let data: Vec<String> = trainer
                .stage_data(i)
                .iter()
                .map(|(dir, n)| format!("{} ({n})", dir.display()))
                .collect();
            eprintln!("stage {name}: samples from {}", data.join(", "));
        }
        let mut bar = StageBar::new(!args.quiet);
        let summary =
            trainer.run_limited(&mut |p| bar.report(p), args.max_steps.map(|n| n as usize))?;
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

/// The terminal's view of the trainer's [`Progress`]: one bar per stage with
/// the last loss, GRPO's reward and the last evaluation's figures.
struct StageBar {
    visible: bool,
    bar: indicatif::ProgressBar,
    metric: String,
}

impl StageBar {
    fn new(visible: bool) -> Self {
        Self {
            visible,
            bar: indicatif::ProgressBar::hidden(),
            metric: String::new(),
        }
    }

    fn report(&mut self, progress: Progress<'_>) {
        match progress {
            Progress::StageStarted {
                stage,
                steps,
                first,
            } => {
                self.bar = if self.visible {
                    indicatif::ProgressBar::new(steps as u64)
                } else {
                    indicatif::ProgressBar::hidden()
                };
                self.bar.set_style(
                    indicatif::ProgressStyle::with_template(
                        "{prefix:>22} [{bar:30}] {pos}/{len} {msg} ({eta})",
                    )
                    .expect("valid template")
                    .progress_chars("=> "),
                );
                self.bar.set_prefix(stage.to_string());
                self.bar.set_position(first as u64);
                self.metric.clear();
            }
            Progress::Step {
                step,
                loss,
                grpo,
                eval,
                ..
            } => {
                if let Some(report) = eval {
                    self.metric = report
                        .heads
                        .iter()
                        .map(|h| match (h.pib, h.ade, h.text_accuracy) {
                            (Some(p), _, _) => format!("{} PIB {p:.0}%", h.head),
                            (_, Some(a), _) => format!("{} ADE {a:.3}", h.head),
                            (_, _, Some(t)) => format!("text acc {t:.0}%"),
                            _ => h.head.clone(),
                        })
                        .collect::<Vec<_>>()
                        .join(" ");
                }
                let reward = grpo.map_or(String::new(), |g| {
                    format!(
                        " reward {:.3} in-box {:.0}%",
                        g.mean_reward,
                        100.0 * g.in_box
                    )
                });
                self.bar
                    .set_message(format!("loss {loss:.4}{reward} {}", self.metric));
                self.bar.set_position(step as u64);
            }
            Progress::StageFinished { .. } => self.bar.finish(),
            Progress::Stopped { .. } => self.bar.abandon(),
        }
    }
}
