//! `pvla robot export`: the robot the planners share, as files other
//! planners read (a URDF and a cuRobo robot configuration), written from
//! `pvla-motion`'s description (`pvla_motion::export`).

use std::path::PathBuf;
use std::process::ExitCode;

use pvla_motion::RobotDescription;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: RobotCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum RobotCommand {
    /// Write `<robot>.urdf` and the cuRobo configuration `<robot>.yml`.
    Export(ExportArgs),
}

#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// Directory to write into (created if missing).
    #[arg(long, default_value = "robot")]
    pub out: PathBuf,
    /// The robot: `wx250s` (the only one shipped).
    #[arg(long, default_value = "wx250s")]
    pub robot: String,
}

pub fn run(args: Args) -> ExitCode {
    let RobotCommand::Export(export) = args.command;
    match write(&export) {
        Ok(paths) => {
            for p in paths {
                println!("wrote {}", p.display());
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("pvla robot export: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Writes the two files; their paths.
pub fn write(args: &ExportArgs) -> Result<Vec<PathBuf>, String> {
    let description = match args.robot.as_str() {
        "wx250s" => RobotDescription::wx250s(),
        other => return Err(format!("unknown robot `{other}` (shipped: wx250s)")),
    };
    let urdf_name = format!("{}.urdf", description.name);
    let urdf = pvla_motion::export::urdf(&description).map_err(|e| e.to_string())?;
    let curobo =
        pvla_motion::export::curobo_config(&description, &urdf_name).map_err(|e| e.to_string())?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| format!("cannot create `{}`: {e}", args.out.display()))?;
    let mut written = Vec::new();
    for (name, text) in [
        (urdf_name.clone(), urdf),
        (format!("{}.yml", description.name), curobo),
    ] {
        let path = args.out.join(name);
        std::fs::write(&path, text)
            .map_err(|e| format!("cannot write `{}`: {e}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn export_writes_the_urdf_and_the_curobo_config_that_names_it() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("robot");
        let paths = write(&ExportArgs {
            out: out.clone(),
            robot: "wx250s".into(),
        })
        .unwrap();
        assert_eq!(paths, [out.join("wx250s.urdf"), out.join("wx250s.yml")]);
        let config = std::fs::read_to_string(&paths[1]).unwrap();
        assert!(config.contains("urdf_path: wx250s.urdf"), "{config}");
        let urdf = std::fs::read_to_string(&paths[0]).unwrap();
        assert!(urdf.starts_with("<?xml"), "{urdf}");
    }

    #[test]
    fn an_unknown_robot_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let e = write(&ExportArgs {
            out: dir.path().into(),
            robot: "ur5".into(),
        })
        .unwrap_err();
        assert!(e.contains("`ur5`") && e.contains("wx250s"), "{e}");
    }
}
