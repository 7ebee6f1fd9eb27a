//! `pvla check <pipeline.toml>`: validate a pipeline file and print it resolved.
//!
//! Everything the contracts crate can check from the file alone happens in
//! [`Pipeline::load`]. This command adds what only the machine and the
//! binary know: whether a `builtin` executor is linked into this binary (the
//! registry of `pvla-executors`), whether a `plugin` library exists, has the
//! `sha256` the pipeline pins and loads and describes itself with its config
//! (in a child process), and then every check `pvla run` makes before its
//! first episode ([`pvla_runner::check_pipeline`]): the model and heads, the
//! world and executor created with their configs, slots, commands, tasks and
//! camera. A remote component that does not answer is reported as "not
//! reachable, not checked", not as an error. Errors are printed with miette as
//! `file:line:column` plus the offending line under a caret; the exit status
//! is 0 for a valid pipeline and 1 otherwise.

use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use miette::{Diagnostic, GraphicalReportHandler, GraphicalTheme};
use pvla_conformance::{Case, SubprocessRunner, Verdict};
use pvla_contracts::camera::CameraSetup;
use pvla_contracts::pipeline::{GRASP_NUMBERS, RELEASE_OVER};
use pvla_contracts::{
    ComponentSource, ContractsError, Pipeline, PipelineDiagnostic, Readout, TransportSection,
};
use pvla_geometry::DepthLookup;
use pvla_runner::{CheckReport, Reached};
use sha2::{Digest, Sha256};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline file to validate.
    pub pipeline: PathBuf,
}

pub fn run(args: Args) -> ExitCode {
    match check(&args) {
        Ok((pipeline, report)) => {
            print!("{}", describe(&pipeline, &report));
            ExitCode::SUCCESS
        }
        Err(error) => {
            eprint!("{}", render(&error));
            ExitCode::FAILURE
        }
    }
}

fn check(args: &Args) -> Result<(Pipeline, CheckReport), ContractsError> {
    let pipeline = Pipeline::load(&args.pipeline)?;
    check_linked(
        &pipeline.executor.source,
        "executor",
        &pvla_execution::builtin_names(),
    )?;
    check_linked(
        &pipeline.world.source,
        "world",
        &pvla_execution::builtin_world_names(),
    )?;
    check_plugin_file(&pipeline.executor.source)?;
    check_plugin_file(&pipeline.world.source)?;
    probe_plugin(
        &pipeline.executor.source,
        &pipeline.executor.config,
        Case::Describe,
    )?;
    probe_plugin(
        &pipeline.world.source,
        &pipeline.world.config,
        Case::WorldDescribe,
    )?;
    let report = pvla_runner::check_pipeline(&pipeline).map_err(|e| match e {
        pvla_runner::RunnerError::Pipeline(c) => c,
        other => ContractsError::from(PipelineDiagnostic::new(
            pipeline.run.output.at.clone(),
            other.to_string(),
        )),
    })?;
    Ok((pipeline, report))
}

/// Load a plugin and describe it with its config in a child process first
/// (`pvla plugin run-case`), so that a plugin that crashes while loading is
/// reported instead of taking `pvla check` down with it.
fn probe_plugin(
    source: &ComponentSource,
    config: &serde_json::Value,
    case: Case,
) -> Result<(), ContractsError> {
    let ComponentSource::Plugin { path, sha256 } = source else {
        return Ok(());
    };
    let program = std::env::current_exe().map_err(|e| {
        ContractsError::at(
            &path.at,
            format!("cannot find this pvla binary to probe the plugin: {e}"),
        )
    })?;
    let config_flag = match case {
        Case::WorldDescribe => "--world-config",
        _ => "--config",
    };
    let mut args: Vec<std::ffi::OsString> = vec![
        "plugin".into(),
        "run-case".into(),
        path.value.clone().into(),
        config_flag.into(),
        config.to_string().into(),
    ];
    if let Some(sha) = sha256 {
        args.extend(["--sha256".into(), sha.value.clone().into()]);
    }
    let result = SubprocessRunner {
        program,
        args,
        timeout: PROBE_TIMEOUT,
    }
    .run(case);
    if result.verdict == Verdict::Pass {
        return Ok(());
    }
    Err(PipelineDiagnostic::new(
        path.at.clone(),
        format!(
            "plugin `{}` failed to load and describe itself with its config: {}",
            path.value.display(),
            result.detail
        ),
    )
    .with_label("plugin library")
    .with_help("`pvla plugin check` runs the whole conformance suite on it")
    .into())
}

/// How long a plugin may take to load and describe itself.
const PROBE_TIMEOUT: Duration = Duration::from_secs(30);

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
    if what == "executor" && pvla_execution::builtin_world_names().contains(&name.value.as_str()) {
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
    let message = error.to_string();
    let line_too_long = error.location().is_some_and(|at| {
        let text = at.file().text();
        let start = text[..at.span().start.min(text.len())]
            .rfind('\n')
            .map_or(0, |i| i + 1);
        let end = text[start..].find('\n').map_or(text.len(), |i| start + i);
        end - start > MAX_LINE
    });
    if line_too_long || message.len() > MAX_EXCERPT {
        // A line of megabytes (a mangled file) must not be echoed whole:
        // one plain line, the message cut short, the place in full.
        let message = excerpt(&message);
        return match error.location() {
            Some(at) => format!("error: [{at}] {message}\n"),
            None => format!("error: {message}\n"),
        };
    }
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
            Some(at) => format!("error: [{at}] {message}\n"),
            None => format!("error: {message}\n"),
        };
    }
    out
}

/// Longest message a diagnostic shows whole.
const MAX_EXCERPT: usize = 2000;

/// Longest source line a diagnostic shows under its caret.
const MAX_LINE: usize = 400;

/// `text` cut to [`MAX_EXCERPT`] bytes (at a character boundary), saying
/// how much was left out.
fn excerpt(text: &str) -> String {
    if text.len() <= MAX_EXCERPT {
        return text.to_string();
    }
    let mut end = MAX_EXCERPT;
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}... ({} more bytes)", &text[..end], text.len() - end)
}

/// The resolved pipeline, one section per block.
fn describe(pipeline: &Pipeline, report: &CheckReport) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{}: valid pipeline", pipeline.path.display());
    describe_backbone(&mut s, pipeline, report);
    describe_slots(&mut s, pipeline, report);
    describe_camera(&mut s, &pipeline.camera);
    describe_world_and_executor(&mut s, pipeline, report);
    describe_grasp(&mut s, pipeline);
    describe_transport(&mut s, &pipeline.transport);
    describe_run(&mut s, &pipeline.run, report);
    s
}

/// The backbone, its checkpoint and what it gives the heads at the
/// camera's image size.
fn describe_backbone(s: &mut String, pipeline: &Pipeline, report: &CheckReport) {
    let _ = writeln!(s, "\nbackbone");
    let backbone = &pipeline.backbone;
    let _ = writeln!(
        s,
        "  {}, checkpoint {}{}",
        backbone.kind(),
        backbone.checkpoint.value.display(),
        backbone
            .heads
            .as_ref()
            .map(|h| format!(", typed heads {}", h.value.display()))
            .unwrap_or_default()
    );
    // `check` has opened it already; the summary says what the kind is.
    if let Ok(registered) = pvla_grounding::readout::find(backbone.kind()) {
        let _ = writeln!(s, "  {}", registered.summary);
    }
    let info = &report.backbone;
    let _ = writeln!(
        s,
        "  for the camera's {}x{} images: hidden size {}, visual tokens {}x{}, text coordinates in {}x{} pixels",
        pipeline.camera.camera.width(),
        pipeline.camera.camera.height(),
        info.hidden_size,
        info.visual_grid.0,
        info.visual_grid.1,
        info.text_frame.0,
        info.text_frame.1
    );
    for note in &info.notes {
        let _ = writeln!(s, "  {note}");
    }
}

/// The contract: each slot's head, geometry, template (with a warning when
/// its head was not trained with it) and lift.
fn describe_slots(s: &mut String, pipeline: &Pipeline, report: &CheckReport) {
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
        for unseen in report
            .unseen_phrasings
            .iter()
            .filter(|u| u.slot == slot.name)
        {
            let _ = writeln!(
                s,
                "     warning: not a phrasing the head was trained with; the nearest is {:?} \
                 (a model may not follow words it has not seen: examples/phrasings/README.md)",
                unseen.nearest
            );
        }
        match slot.lift {
            pvla_contracts::SlotLift::Point => {}
            pvla_contracts::SlotLift::FootprintCentre {
                radius_m: Some(radius),
            } => {
                let _ = writeln!(s, "     lift: footprint_centre within {radius} m");
            }
            lift => {
                let _ = writeln!(s, "     lift: {}", lift.as_str());
            }
        }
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
}

/// Where the world and the executor come from and what they answered.
fn describe_world_and_executor(s: &mut String, pipeline: &Pipeline, report: &CheckReport) {
    let _ = writeln!(s, "\nworld");
    describe_source(s, &pipeline.world.source);
    let _ = writeln!(s, "  config {}", pipeline.world.config);
    describe_reached(s, &report.world, |w| {
        format!(
            "`{}` {}, robot {}, accepts {}",
            w.name,
            w.version,
            w.robot,
            command_list(&w.commands)
        )
    });

    let _ = writeln!(s, "\nexecutor");
    describe_source(s, &pipeline.executor.source);
    let _ = writeln!(s, "  config {}", pipeline.executor.config);
    describe_reached(s, &report.executor, |e| {
        format!(
            "`{}` {} ({}), sends {}",
            e.name,
            e.version,
            e.kind.as_str(),
            command_list(&e.commands)
        )
    });
    let _ = writeln!(
        s,
        "  collision world from {}, at most {} calls per episode",
        pipeline.executor.collision, pipeline.executor.max_calls
    );
}

/// The transport between this process and remote components.
fn describe_transport(s: &mut String, transport: &TransportSection) {
    let _ = writeln!(s, "\ntransport");
    match transport {
        TransportSection::Local => {
            let _ = writeln!(s, "  local (in process)");
        }
        TransportSection::Zenoh {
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
        TransportSection::Lcm { url } => {
            let _ = writeln!(s, "  lcm, url {}", url.value);
        }
    }
}

/// The episodes a run plans.
fn describe_run(s: &mut String, run: &pvla_contracts::RunConfig, report: &CheckReport) {
    let tasks: Vec<&str> = run.tasks.iter().map(|t| t.value.as_str()).collect();
    let _ = writeln!(s, "\nrun");
    match &run.suite {
        Some(suite) => writeln!(
            s,
            "  suite {} (the world's tasks of that name)",
            suite.value
        ),
        None => writeln!(s, "  tasks {}", tasks.join(", ")),
    }
    .ok();
    let layouts = match run.seed {
        Some(seed) => format!("randomized layouts from seed {seed}"),
        None => "canonical layouts".to_string(),
    };
    let workers = match run.workers {
        1 => String::new(),
        n => format!(", {n} workers"),
    };
    let _ = writeln!(
        s,
        "  {} episodes per task, {layouts}{workers}, output {}",
        run.episodes,
        run.output.value.display()
    );
    let _ = match report.episodes {
        Some(n) => writeln!(s, "  {n} episodes planned"),
        None => writeln!(
            s,
            "  episodes planned: unknown (the world that names the suite's tasks did not answer)"
        ),
    };
}

/// The grasp from perception: every `[grasp]` key with its value and
/// meaning, from the reader's own table.
fn describe_grasp(s: &mut String, pipeline: &Pipeline) {
    let _ = writeln!(s, "\ngrasp from perception ([grasp] over the defaults)");
    for number in GRASP_NUMBERS {
        let _ = writeln!(
            s,
            "  {} = {}: {}",
            number.key,
            number.value(&pipeline.grasp),
            number.meaning
        );
    }
    let _ = writeln!(
        s,
        "  {RELEASE_OVER} = {}: what the release puts over the PLACE point",
        pipeline.release_over.as_str()
    );
}

/// What a world or executor said of itself, or why it could not be asked.
fn describe_reached<T>(s: &mut String, reached: &Reached<T>, line: impl Fn(&T) -> String) {
    let _ = match reached {
        Reached::Described(d) => writeln!(s, "  described: {}", line(d)),
        Reached::NotReachable(why) => writeln!(s, "  not reachable, not checked: {why}"),
    };
}

fn command_list(commands: &[pvla_interface::CommandKind]) -> String {
    commands
        .iter()
        .map(|c| c.as_str())
        .collect::<Vec<_>>()
        .join(", ")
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
