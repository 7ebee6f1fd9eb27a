//! `pvla check <pipeline.toml>`: validate a pipeline file and print it resolved.
//!
//! Everything the contracts crate can check from the file alone happens in
//! [`Pipeline::load`]. This command adds what only the machine and the
//! binary know: whether a `builtin` executor is linked into this binary (the
//! registry of `pvla-executors`), and whether a `plugin` library exists and
//! has the `sha256` the pipeline pins. Errors are printed with miette as
//! `file:line:column` plus the offending line under a caret; the exit status
//! is 0 for a valid pipeline and 1 otherwise.

use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use miette::{Diagnostic, GraphicalReportHandler, GraphicalTheme};
use pvla_contracts::camera::CameraSetup;
use pvla_contracts::{
    Backbone, ComponentSource, ContractsError, Pipeline, PipelineDiagnostic, Readout, Transport,
};
use pvla_geometry::DepthLookup;
use sha2::{Digest, Sha256};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline file to validate.
    pub pipeline: PathBuf,
}

pub fn run(args: Args) -> ExitCode {
    match check(&args) {
        Ok(pipeline) => {
            print!("{}", describe(&pipeline));
            ExitCode::SUCCESS
        }
        Err(error) => {
            eprint!("{}", render(&error));
            ExitCode::FAILURE
        }
    }
}

fn check(args: &Args) -> Result<Pipeline, ContractsError> {
    let pipeline = Pipeline::load(&args.pipeline)?;
    check_linked(
        &pipeline.executor.source,
        "executor",
        &pvla_executors::builtin_names(),
    )?;
    check_linked(
        &pipeline.world.source,
        "world",
        &pvla_executors::builtin_world_names(),
    )?;
    check_plugin_file(&pipeline.executor.source)?;
    check_plugin_file(&pipeline.world.source)?;
    check_builtin_agreement(&pipeline)?;
    Ok(pipeline)
}

/// When executor and world are both built in, create them with their
/// configs and check that they agree with each other and the contract, as
/// `pvla run` does before its first episode.
fn check_builtin_agreement(pipeline: &Pipeline) -> Result<(), ContractsError> {
    let (ComponentSource::Builtin { name: executor }, ComponentSource::Builtin { name: world }) =
        (&pipeline.executor.source, &pipeline.world.source)
    else {
        return Ok(());
    };
    let at_executor =
        |e: String| ContractsError::from(PipelineDiagnostic::new(executor.at.clone(), e));
    let at_world = |e: String| ContractsError::from(PipelineDiagnostic::new(world.at.clone(), e));
    let e = pvla_executors::create_builtin(&executor.value, &pipeline.executor.config)
        .map_err(|e| at_executor(e.to_string()))?;
    let w = pvla_executors::create_builtin_world(&world.value, &pipeline.world.config)
        .map_err(|e| at_world(e.to_string()))?;
    pvla_runner::episode::check_agreement(pipeline, &e.describe(), &w.describe()).map_err(|e| {
        match e {
            pvla_runner::RunnerError::Pipeline(c) => c,
            other => at_executor(other.to_string()),
        }
    })
}

/// A `plugin` library must exist, with the pinned hash if any.
fn check_plugin_file(source: &ComponentSource) -> Result<(), ContractsError> {
    let ComponentSource::Plugin { path, sha256 } = source else {
        return Ok(());
    };
    let bytes = std::fs::read(&path.value).map_err(|error| {
        ContractsError::from(
            PipelineDiagnostic::new(
                path.at.clone(),
                format!("cannot read plugin `{}`: {error}", path.value.display()),
            )
            .with_label("plugin library")
            .with_help("a plugin path is relative to the file that names it"),
        )
    })?;
    if let Some(expected) = sha256 {
        let actual: String = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        if actual != expected.value {
            return Err(PipelineDiagnostic::new(
                expected.at.clone(),
                format!(
                    "plugin `{}` has sha256 {actual}, but the pipeline pins {}",
                    path.value.display(),
                    expected.value
                ),
            )
            .with_label("pinned hash")
            .with_help("rebuild the plugin you meant, or update `sha256`")
            .into());
        }
    }
    Ok(())
}

/// A `builtin` executor (world) must be linked into this binary.
fn check_linked(
    source: &ComponentSource,
    what: &str,
    linked: &[&'static str],
) -> Result<(), ContractsError> {
    let ComponentSource::Builtin { name } = source else {
        return Ok(());
    };
    if linked.contains(&name.value.as_str()) {
        return Ok(());
    }
    let mut help = if linked.is_empty() {
        format!("this pvla binary links no built-in {what}s")
    } else {
        format!(
            "built-in {what}s linked into this pvla: {}",
            linked.join(", ")
        )
    };
    if what == "executor" && pvla_executors::builtin_world_names().contains(&name.value.as_str()) {
        help = format!(
            "`{}` is a world: name it in [world], and an executor such as `motion-planner` in [executor]",
            name.value
        );
    }
    Err(PipelineDiagnostic::new(
        name.at.clone(),
        format!("unknown built-in {what} `{}`", name.value),
    )
    .with_label(format!("not a built-in {what} of this binary"))
    .with_help(help)
    .into())
}

fn describe_source(s: &mut String, source: &ComponentSource) {
    match source {
        ComponentSource::Builtin { name } => {
            let _ = writeln!(s, "  built-in `{}` (linked)", name.value);
        }
        ComponentSource::Plugin { path, sha256 } => {
            let _ = writeln!(s, "  plugin {}", path.value.display());
            if let Some(sha) = sha256 {
                let _ = writeln!(s, "  sha256 {}", sha.value);
            }
        }
        ComponentSource::Remote { key, timeout_ms } => {
            let _ = writeln!(s, "  remote `{}`, timeout {timeout_ms} ms", key.value);
        }
    }
}

/// The diagnostic as text. On a terminal: colours, and long messages
/// wrapped to its width; otherwise plain and unwrapped, so that a tool
/// reading the output finds each message and `[file:line:column]` whole.
pub(crate) fn render(error: &ContractsError) -> String {
    let terminal = std::io::stderr().is_terminal();
    let theme = if terminal {
        GraphicalTheme::unicode()
    } else {
        GraphicalTheme::unicode_nocolor()
    };
    let mut out = String::new();
    let handler = GraphicalReportHandler::new_themed(theme).with_wrap_lines(terminal);
    if handler
        .render_report(&mut out, error as &dyn Diagnostic)
        .is_err()
    {
        // miette failed to lay out the source: fall back to one plain line.
        out = match error.location() {
            Some(at) => format!("error: {at}: {error}\n"),
            None => format!("error: {error}\n"),
        };
    }
    out
}

/// The resolved pipeline, one section per block.
fn describe(pipeline: &Pipeline) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{}: valid pipeline", pipeline.path.display());
    let _ = writeln!(s, "\nbackbone");
    match &pipeline.backbone {
        Backbone::Embedded { weights } => {
            let _ = writeln!(s, "  embedded, weights {}", weights.value.display());
        }
        Backbone::Qwen25Vl { checkpoint } => {
            let _ = writeln!(s, "  qwen2_5_vl, checkpoint {}", checkpoint.value.display());
            // The weights are fetched separately: their absence is a warning, not an error.
            if let Err(e) = pvla_grounding::qwen2_5_vl::CheckpointFiles::locate(&checkpoint.value) {
                let _ = writeln!(s, "  warning: {e}");
            }
        }
    }

    let _ = writeln!(s, "\nslots (execution order): slot -> head -> geometry");
    for slot in &pipeline.contract.slots {
        let head = &pipeline.heads[&slot.head];
        let readout = match slot.readout {
            Readout::Direct => String::new(),
            Readout::HeatmapPeak => " via its peak".to_string(),
        };
        let lora = head
            .spec
            .lora()
            .map(|l| format!(", lora {l}"))
            .unwrap_or_default();
        let _ = writeln!(
            s,
            "  {}. {} -> {} ({}{lora}) -> {}; consumes a {}{readout}",
            slot.order,
            slot.name,
            slot.head,
            head.spec.kind(),
            slot.emits,
            slot.consumes,
        );
        let default = if slot.default_template {
            " (default)"
        } else {
            ""
        };
        let _ = writeln!(s, "     template{default}: {:?}", slot.template.text());
    }
    let unused: Vec<&str> = pipeline
        .heads
        .keys()
        .filter(|h| !pipeline.contract.slots.iter().any(|s| &s.head == *h))
        .map(String::as_str)
        .collect();
    if !unused.is_empty() {
        let _ = writeln!(s, "  heads bound to no slot: {}", unused.join(", "));
    }
    if !pipeline.contract.task_fields.is_empty() {
        let _ = writeln!(
            s,
            "  task fields: {}",
            pipeline.contract.task_fields.join(", ")
        );
    }

    describe_camera(&mut s, &pipeline.camera);

    let _ = writeln!(s, "\nworld");
    describe_source(&mut s, &pipeline.world.source);
    let _ = writeln!(s, "  config {}", pipeline.world.config);

    let _ = writeln!(s, "\nexecutor");
    describe_source(&mut s, &pipeline.executor.source);
    let _ = writeln!(s, "  config {}", pipeline.executor.config);
    let _ = writeln!(
        s,
        "  collision world from {}, at most {} calls per episode",
        pipeline.executor.collision, pipeline.executor.max_calls
    );

    let _ = writeln!(s, "\ntransport");
    match &pipeline.transport {
        Transport::Local => {
            let _ = writeln!(s, "  local (in process)");
        }
        Transport::Zenoh {
            listen,
            connect,
            config_file,
        } => {
            let _ = writeln!(
                s,
                "  zenoh, listen [{}], connect [{}]",
                listen.join(", "),
                connect.join(", ")
            );
            if let Some(file) = config_file {
                let _ = writeln!(s, "  config file {}", file.value.display());
            }
        }
        Transport::Lcm { url } => {
            let _ = writeln!(s, "  lcm, url {}", url.value);
        }
    }

    let run = &pipeline.run;
    let tasks: Vec<&str> = run.tasks.iter().map(|t| t.value.as_str()).collect();
    let _ = writeln!(s, "\nrun");
    let _ = writeln!(s, "  tasks {}", tasks.join(", "));
    let layouts = match run.seed {
        Some(seed) => format!("randomized layouts from seed {seed}"),
        None => "canonical layouts".to_string(),
    };
    let _ = writeln!(
        s,
        "  {} episodes per task, {layouts}, output {}",
        run.episodes,
        run.output.value.display()
    );
    s
}

fn describe_camera(s: &mut String, setup: &CameraSetup) {
    let k = &setup.camera;
    let pose = &setup.robot_from_camera;
    let _ = writeln!(s, "\ncamera");
    if let Some(preset) = &setup.preset {
        let _ = writeln!(s, "  preset {preset}");
    }
    let _ = writeln!(s, "  {} x {} px", k.width(), k.height());
    let _ = writeln!(
        s,
        "  K = [[{}, 0, {}], [0, {}, {}], [0, 0, 1]]",
        k.fx(),
        k.cx(),
        k.fy(),
        k.cy()
    );
    let _ = writeln!(
        s,
        "  robot_from_camera: translation {:?} m, rotation xyzw {:?}",
        pose.translation().to_array(),
        pose.to_quat_xyzw().map(|c| (c * 1e9).round() / 1e9)
    );
    let lookup = match setup.depth.lookup {
        DepthLookup::Exact => "the pixel's own depth".to_string(),
        DepthLookup::WindowMedian { size } => format!("the median of a {size}x{size} window"),
        DepthLookup::ExactOrWindowMedian { size } => {
            format!("the pixel's depth, else the median of a {size}x{size} window")
        }
    };
    let _ = writeln!(
        s,
        "  depth: {lookup}, valid in [{}, {}] m",
        setup.depth.range.min_m(),
        setup.depth.range.max_m()
    );
}
