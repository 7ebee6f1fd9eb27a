//! The plugin conformance suite behind `pvla plugin check`, for executors
//! and worlds.
//!
//! Each [`Case`] is self-contained: it loads the plugin, creates its own
//! executor or world and destroys it, so cases can run in any order and each
//! one can run in a process of its own. [`run_suite`] takes the runner as a
//! closure: [`run_case`] runs a case in this process, [`SubprocessRunner`]
//! runs each case in a child process, so that a plugin that crashes or hangs
//! on bad input is reported as a failed case instead of taking the checker
//! down with it. Which cases run is decided by what the library exports
//! ([`exported_kinds`]): `pvla_executor_vtable` gets the executor cases,
//! `pvla_world_vtable` the world cases, both both.
//!
//! The NaN / infinity cases send their requests and commands without the
//! host's own checks, because what is under test is whether the plugin
//! refuses them.

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pvla_interface::{
    ApplyReport, CameraModel, CollisionSource, CollisionWorld, Command as WorldCommand,
    CommandKind, ConsumedSlot, DepthImage, EndEffectorDeltas, EpisodeSpec, Evaluation,
    ExecuteRequest, ExecutorDescription, ExecutorKind, GeometryKind, GraspPose, GraspSource,
    GripperAction, GripperCommand, Heatmap, JointTrajectory, JointVelocities, Observation, Pose,
    RgbImage, RobotState, SceneBox, SlotTarget, WorldDescription,
};
use serde::{Deserialize, Serialize};

use pvla_execution::{ExecutionError, abi};
use pvla_plugin_host::{Opened, PluginInstance, PluginLibrary, WorldInstance, WorldLibrary};

/// The key the unknown-key cases add to the config; no plugin should know it.
pub const UNKNOWN_CONFIG_KEY: &str = "pvla_conformance_unknown_key";

/// How many `execute` calls `execute_valid` makes at most before it stops
/// waiting for `done`.
pub const MAX_STEPS: u32 = 200;

/// How far `execute_unreachable` puts its targets from the robot's base:
/// beyond the reach of any tabletop arm.
pub const UNREACHABLE_DISTANCE_M: f64 = 20.0;

/// What a library is checked as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PluginKind {
    Executor,
    World,
}

/// The kinds a library exports (by its `pvla_executor_*` and `pvla_world_*`
/// symbols), executor first. Opens the library in this process (its
/// initialisers run here) but calls nothing in it.
pub fn exported_kinds(plugin: &Path) -> Result<Vec<PluginKind>, ExecutionError> {
    let opened = Opened::open(plugin, None)?;
    let mut kinds = Vec::new();
    if opened.exports(abi::VTABLE_SYMBOL) || opened.exports(abi::ABI_VERSION_SYMBOL) {
        kinds.push(PluginKind::Executor);
    }
    if opened.exports(abi::WORLD_VTABLE_SYMBOL) || opened.exports(abi::WORLD_ABI_VERSION_SYMBOL) {
        kinds.push(PluginKind::World);
    }
    Ok(kinds)
}

/// One conformance check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Case {
    /// The library loads, exports both executor symbols, and speaks this host's ABI version.
    AbiVersion,
    /// `create` with the given config succeeds and `describe` returns a valid description.
    Describe,
    /// `create` with `{}` returns an executor or an error, without crashing.
    CreateEmptyConfig,
    /// `create` with a config that is not an object (`[]`) is refused.
    CreateNonObjectConfig,
    /// `create` with the given config is accepted, and with an unknown key
    /// added is refused naming the key.
    CreateUnknownKey,
    /// `reset` returns a JSON object.
    Reset,
    /// `execute` from step 0 (targets for every slot, grasps where asked,
    /// an observation, a collision world) until `done` or [`MAX_STEPS`]:
    /// every answer is valid and sends only described commands.
    ExecuteValid,
    /// `execute` with every target [`UNREACHABLE_DISTANCE_M`] away: the
    /// executor refuses the request or answers a failure (a valid stage and
    /// reason), every answer valid on the way; a planner that reports done
    /// without a failure fails the case.
    ExecuteUnreachable,
    /// With the `failure_config` the user gives (one under which the
    /// plugin's episode must fail), the valid episode ends in a failure with
    /// a valid stage and reason. Skipped when no such config is given.
    ExecuteFailureConfig,
    /// `execute` with a NaN position is refused.
    ExecuteNanPosition,
    /// `execute` with an infinite position is refused.
    ExecuteInfinitePosition,
    /// `execute` with a NaN image point is refused.
    ExecuteNanImagePoint,
    /// `execute` with an infinite orientation component is refused.
    ExecuteInfiniteOrientation,
    /// `execute` with a NaN heatmap value is refused.
    ExecuteNanHeatmap,
    /// `execute` with a NaN trajectory waypoint is refused.
    ExecuteNanWaypoint,
    /// `execute` with a NaN grasp field is refused.
    ExecuteNanGrasp,
    /// After refusing a NaN request, the same executor still executes a valid one.
    ExecuteAfterRefusal,
    /// `destroy` after use returns.
    Destroy,
    /// The library exports both world symbols and speaks this host's world ABI version.
    WorldAbiVersion,
    /// The world describes itself: name, version, at least one task and one command.
    WorldDescribe,
    /// World `create` with `[]` is refused.
    WorldCreateNonObjectConfig,
    /// World `create` with the given config is accepted, and with an
    /// unknown key added is refused naming the key.
    WorldCreateUnknownKey,
    /// `reset` (first described task, episode 0) returns a valid observation.
    WorldReset,
    /// `observe` after `reset` returns a valid observation.
    WorldObserve,
    /// Each described command kind, built small and valid, is applied with a valid report.
    WorldApplyEachCommand,
    /// A command holding NaN is refused, and the world still applies a valid one.
    WorldApplyRefused,
    /// `evaluate` right after `reset` (nothing done) returns a valid
    /// evaluation that is not a success.
    WorldEvaluate,
    /// `destroy` after use returns.
    WorldDestroy,
}

impl Case {
    /// The executor cases, in the order they run.
    pub const EXECUTOR: [Case; 18] = [
        Case::AbiVersion,
        Case::Describe,
        Case::CreateEmptyConfig,
        Case::CreateNonObjectConfig,
        Case::CreateUnknownKey,
        Case::Reset,
        Case::ExecuteValid,
        Case::ExecuteUnreachable,
        Case::ExecuteFailureConfig,
        Case::ExecuteNanPosition,
        Case::ExecuteInfinitePosition,
        Case::ExecuteNanImagePoint,
        Case::ExecuteInfiniteOrientation,
        Case::ExecuteNanHeatmap,
        Case::ExecuteNanWaypoint,
        Case::ExecuteNanGrasp,
        Case::ExecuteAfterRefusal,
        Case::Destroy,
    ];

    /// The world cases, in the order they run.
    pub const WORLD: [Case; 10] = [
        Case::WorldAbiVersion,
        Case::WorldDescribe,
        Case::WorldCreateNonObjectConfig,
        Case::WorldCreateUnknownKey,
        Case::WorldReset,
        Case::WorldObserve,
        Case::WorldApplyEachCommand,
        Case::WorldApplyRefused,
        Case::WorldEvaluate,
        Case::WorldDestroy,
    ];

    /// Every case, executor cases first.
    pub fn all() -> impl Iterator<Item = Case> {
        Case::EXECUTOR.into_iter().chain(Case::WORLD)
    }

    /// The cases of `kind`.
    pub fn of(kind: PluginKind) -> &'static [Case] {
        match kind {
            PluginKind::Executor => &Case::EXECUTOR,
            PluginKind::World => &Case::WORLD,
        }
    }

    /// What the case checks.
    pub fn kind(self) -> PluginKind {
        if Case::WORLD.contains(&self) {
            PluginKind::World
        } else {
            PluginKind::Executor
        }
    }

    /// The case's name, as shown in the table and passed to `--case`.
    pub fn name(self) -> &'static str {
        match self {
            Case::AbiVersion => "abi_version",
            Case::Describe => "describe",
            Case::CreateEmptyConfig => "create_empty_config",
            Case::CreateNonObjectConfig => "create_non_object_config",
            Case::CreateUnknownKey => "create_unknown_key",
            Case::Reset => "reset",
            Case::ExecuteValid => "execute_valid",
            Case::ExecuteUnreachable => "execute_unreachable",
            Case::ExecuteFailureConfig => "execute_failure_config",
            Case::ExecuteNanPosition => "execute_nan_position",
            Case::ExecuteInfinitePosition => "execute_infinite_position",
            Case::ExecuteNanImagePoint => "execute_nan_image_point",
            Case::ExecuteInfiniteOrientation => "execute_infinite_orientation",
            Case::ExecuteNanHeatmap => "execute_nan_heatmap",
            Case::ExecuteNanWaypoint => "execute_nan_waypoint",
            Case::ExecuteNanGrasp => "execute_nan_grasp",
            Case::ExecuteAfterRefusal => "execute_after_refusal",
            Case::Destroy => "destroy",
            Case::WorldAbiVersion => "world_abi_version",
            Case::WorldDescribe => "world_describe",
            Case::WorldCreateNonObjectConfig => "world_create_non_object_config",
            Case::WorldCreateUnknownKey => "world_create_unknown_key",
            Case::WorldReset => "world_reset",
            Case::WorldObserve => "world_observe",
            Case::WorldApplyEachCommand => "world_apply_each_command",
            Case::WorldApplyRefused => "world_apply_refused",
            Case::WorldEvaluate => "world_evaluate",
            Case::WorldDestroy => "world_destroy",
        }
    }

    /// The case called `name`; the error lists the known names.
    pub fn from_name(name: &str) -> Result<Case, ExecutionError> {
        Case::all().find(|c| c.name() == name).ok_or_else(|| {
            ExecutionError::InvalidRequest(format!(
                "unknown conformance case `{name}` (known: {})",
                Case::all().map(Case::name).collect::<Vec<_>>().join(", ")
            ))
        })
    }
}

/// What to check and with which inputs.
#[derive(Debug, Clone)]
pub struct ConformanceOptions {
    pub plugin: PathBuf,
    /// Pin the file, as a pipeline's `sha256` would.
    pub sha256: Option<String>,
    /// A config the plugin accepts (a JSON object); for a library exporting
    /// only a world, the world's.
    pub config: serde_json::Value,
    /// The world's config when the library exports both kinds; `None`: `config`.
    pub world_config: Option<serde_json::Value>,
    /// An executor config under which the plugin's episode must end in a
    /// failure (`execute_failure_config`); `None` skips that case.
    pub failure_config: Option<serde_json::Value>,
    /// The episode the executor's `reset` is called with (a world is reset
    /// to its first described task, episode 0).
    pub episode: EpisodeSpec,
}

impl ConformanceOptions {
    /// The suite for `plugin` with `config`, as `pvla plugin check` runs it
    /// by default: no pinned hash, the same config for a world the library
    /// also exports, no failure config, task `conformance` episode 0.
    pub fn new(plugin: impl Into<PathBuf>, config: serde_json::Value) -> ConformanceOptions {
        ConformanceOptions {
            plugin: plugin.into(),
            sha256: None,
            config,
            world_config: None,
            failure_config: None,
            episode: EpisodeSpec {
                task: "conformance".into(),
                episode: 0,
                seed: None,
            },
        }
    }

    /// Every case in this process, one after another.
    pub fn run(&self) -> ConformanceReport {
        run_suite(self, |case| run_case(case, self))
    }

    fn config_for(&self, kind: PluginKind) -> &serde_json::Value {
        match (kind, &self.world_config) {
            (PluginKind::World, Some(config)) => config,
            _ => &self.config,
        }
    }
}

/// How a case ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Pass,
    Fail,
    /// Not run, for want of an input only the user can give (the detail
    /// says which); not a failure, and shown as `skip`.
    Skip,
}

/// The result of one case.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseResult {
    pub case: Case,
    pub verdict: Verdict,
    pub detail: String,
}

impl CaseResult {
    pub fn failed(case: Case, detail: impl Into<String>) -> CaseResult {
        CaseResult {
            case,
            verdict: Verdict::Fail,
            detail: detail.into(),
        }
    }

    /// Passed or skipped: nothing wrong was found.
    pub fn ok(&self) -> bool {
        self.verdict != Verdict::Fail
    }
}

/// The results of a suite: executor cases, then world cases, each in
/// [`Case::EXECUTOR`] / [`Case::WORLD`] order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConformanceReport {
    /// The plugin file checked, or the key of the remote world.
    pub target: String,
    pub results: Vec<CaseResult>,
}

impl ConformanceReport {
    /// No case failed (skipped ones are not failures).
    pub fn passed(&self) -> bool {
        self.results.iter().all(CaseResult::ok)
    }

    /// How many cases ended with `verdict`.
    pub fn count(&self, verdict: Verdict) -> usize {
        self.results.iter().filter(|r| r.verdict == verdict).count()
    }

    pub fn failures(&self) -> usize {
        self.count(Verdict::Fail)
    }

    /// The results as an aligned text table, one case a line.
    pub fn table(&self) -> String {
        let width = Case::all().map(|c| c.name().len()).max().unwrap_or(0);
        let mut out = format!("{:width$}  result  detail\n", "case");
        for r in &self.results {
            let verdict = match r.verdict {
                Verdict::Pass => "pass",
                Verdict::Fail => "FAIL",
                Verdict::Skip => "skip",
            };
            // Keep each row on one line: a plugin's message may span several.
            let detail = r.detail.replace('\n', " | ");
            out.push_str(&format!(
                "{:width$}  {verdict:6}  {detail}\n",
                r.case.name()
            ));
        }
        out
    }
}

/// Runs the cases of every kind the library exports with `runner` (a library
/// that cannot be opened, or exports neither, gets the executor cases, whose
/// first case reports why). Within a kind, when its ABI case fails the other
/// cases are reported as failed without being run.
pub fn run_suite(
    options: &ConformanceOptions,
    mut runner: impl FnMut(Case) -> CaseResult,
) -> ConformanceReport {
    let kinds = match exported_kinds(&options.plugin) {
        Ok(kinds) if !kinds.is_empty() => kinds,
        _ => vec![PluginKind::Executor],
    };
    let mut results = Vec::new();
    for kind in kinds {
        results.extend(run_gated(
            Case::of(kind),
            &mut runner,
            "not run: the plugin did not load",
        ));
    }
    ConformanceReport {
        target: options.plugin.display().to_string(),
        results,
    }
}

/// Runs one case in this process.
pub fn run_case(case: Case, options: &ConformanceOptions) -> CaseResult {
    if case == Case::ExecuteFailureConfig && options.failure_config.is_none() {
        return CaseResult {
            case,
            verdict: Verdict::Skip,
            detail: "no failure config given (`pvla plugin check --failure-config JSON`: a config \
                     under which the episode must fail)"
                .into(),
        };
    }
    let checked = match case.kind() {
        PluginKind::Executor => check_executor(case, options),
        PluginKind::World => check_world(case, options),
    };
    let (verdict, detail) = match checked {
        Ok(detail) => (Verdict::Pass, detail),
        Err(detail) => (Verdict::Fail, detail),
    };
    CaseResult {
        case,
        verdict,
        detail,
    }
}

type Checked = Result<String, String>;

/// The unknown-key check: the base config must be accepted first (else a
/// refusal of config + key shows nothing), then config + key refused with
/// an invalid-config status and a message naming the key.
fn check_unknown_key<T>(
    config: &serde_json::Value,
    mut create: impl FnMut(&str) -> Result<T, ExecutionError>,
) -> Checked {
    let base = config.to_string();
    if let Err(e) = create(&base) {
        return Err(format!(
            "the base config {base} is refused ({e}), so a refusal with an unknown key \
             added shows nothing; pass a config the plugin accepts"
        ));
    }
    let text = with_unknown_key(config)?;
    let refusal = expect_config_refusal(create(&text), &text)?;
    if !refusal.contains(UNKNOWN_CONFIG_KEY) {
        return Err(format!(
            "{refusal}; the message does not name the unknown key `{UNKNOWN_CONFIG_KEY}`"
        ));
    }
    Ok(refusal)
}

fn with_unknown_key(config: &serde_json::Value) -> Result<String, String> {
    let mut object = config
        .as_object()
        .cloned()
        .ok_or_else(|| format!("the config to check with is not an object: {config}"))?;
    object.insert(UNKNOWN_CONFIG_KEY.into(), serde_json::Value::Bool(true));
    Ok(serde_json::Value::Object(object).to_string())
}

fn check_executor(case: Case, options: &ConformanceOptions) -> Checked {
    let library = PluginLibrary::load(&options.plugin, options.sha256.as_deref())
        .map_err(|e| e.to_string())?;
    let config = options.config_for(PluginKind::Executor);
    let config_text = config.to_string();
    let create = || {
        library
            .instantiate(&config_text)
            .map_err(|e| format!("create failed: {e}"))
    };
    // Created with `text`, described and reset: ready to execute.
    let ready_with = |text: &str| -> Result<(PluginInstance, ExecutorDescription), String> {
        let mut instance = library
            .instantiate(text)
            .map_err(|e| format!("create failed: {e}"))?;
        let description = instance
            .describe()
            .map_err(|e| format!("describe failed: {e}"))?;
        instance
            .reset(&options.episode)
            .map_err(|e| format!("reset failed: {e}"))?;
        Ok((instance, description))
    };
    let ready = || ready_with(&config_text);
    match case {
        Case::AbiVersion => Ok(format!(
            "plugin ABI {}, host ABI {}; sha256 {}",
            library.abi_version(),
            abi::PVLA_EXECUTOR_ABI_VERSION,
            library.sha256()
        )),
        Case::Describe => {
            let description = create()?.describe().map_err(|e| e.to_string())?;
            check_description(&description)
        }
        Case::CreateEmptyConfig => match library.instantiate("{}") {
            Ok(_) => Ok("accepted `{}`".into()),
            Err(e @ ExecutionError::PluginProtocol { .. }) => Err(e.to_string()),
            Err(e) => Ok(format!("refused `{{}}`: {e}")),
        },
        Case::CreateNonObjectConfig => expect_config_refusal(library.instantiate("[]"), "[]"),
        Case::CreateUnknownKey => check_unknown_key(config, |text| library.instantiate(text)),
        Case::Reset => {
            let mut instance = create()?;
            instance
                .reset(&options.episode)
                .map_err(|e| e.to_string())?;
            Ok(format!(
                "episode {}#{} accepted",
                options.episode.task, options.episode.episode
            ))
        }
        Case::ExecuteValid => {
            let (mut instance, description) = ready()?;
            let request = valid_request(&description.slots)?;
            Ok(run_episode(&mut instance, &description, request)?.to_string())
        }
        Case::ExecuteUnreachable => {
            let (mut instance, description) = ready()?;
            let request = unreachable_request(&description.slots)?;
            match run_episode(&mut instance, &description, request) {
                Err(EpisodeError::Refused(m)) => Ok(format!(
                    "refused targets {UNREACHABLE_DISTANCE_M} m away: {m}"
                )),
                Err(EpisodeError::Broken(m)) => Err(m),
                Ok(outcome @ EpisodeOutcome::Failed { .. }) => Ok(outcome.to_string()),
                Ok(outcome @ EpisodeOutcome::Succeeded { .. })
                    if description.kind == ExecutorKind::Planner =>
                {
                    Err(format!(
                        "a planner reported done without a failure for targets \
                         {UNREACHABLE_DISTANCE_M} m away ({outcome})"
                    ))
                }
                Ok(outcome) => Ok(format!(
                    "{outcome}; no failure reported for targets {UNREACHABLE_DISTANCE_M} m away"
                )),
            }
        }
        Case::ExecuteFailureConfig => {
            let failure_config = options
                .failure_config
                .as_ref()
                .map(serde_json::Value::to_string)
                .unwrap_or_default();
            let (mut instance, description) = ready_with(&failure_config)
                .map_err(|e| format!("with the failure config {failure_config}: {e}"))?;
            let request = valid_request(&description.slots)?;
            match run_episode(&mut instance, &description, request) {
                Ok(outcome @ EpisodeOutcome::Failed { .. }) => Ok(outcome.to_string()),
                Ok(outcome) => Err(format!(
                    "with the failure config {failure_config} the episode did not fail: {outcome}"
                )),
                Err(e) => Err(e.to_string()),
            }
        }
        Case::ExecuteNanPosition
        | Case::ExecuteInfinitePosition
        | Case::ExecuteNanImagePoint
        | Case::ExecuteInfiniteOrientation
        | Case::ExecuteNanHeatmap
        | Case::ExecuteNanWaypoint
        | Case::ExecuteNanGrasp => {
            let (mut instance, description) = ready()?;
            let (request, what) = non_finite_request(case, &description.slots)?;
            expect_request_refusal(instance.execute_unchecked(&request), &what)
        }
        Case::ExecuteAfterRefusal => {
            let (mut instance, description) = ready()?;
            let (bad, what) = non_finite_request(Case::ExecuteNanPosition, &description.slots)?;
            expect_request_refusal(instance.execute_unchecked(&bad), &what)?;
            let good = valid_request(&description.slots)?;
            instance
                .execute_unchecked(&good)
                .map_err(|e| format!("refused {what}, then failed a valid request: {e}"))?;
            Ok("a valid request after a refused one succeeds".into())
        }
        Case::Destroy => {
            let (mut instance, description) = ready()?;
            instance
                .execute_unchecked(&valid_request(&description.slots)?)
                .map_err(|e| e.to_string())?;
            drop(instance);
            Ok("destroyed after reset and execute".into())
        }
        other => Err(format!("{} is not an executor case", other.name())),
    }
}

/// How an episode of [`run_episode`] ended, every answer valid.
enum EpisodeOutcome {
    Succeeded {
        targets: usize,
        steps: u32,
        commands: usize,
    },
    Failed {
        targets: usize,
        step: u32,
        stage: String,
        reason: String,
    },
    NotDone {
        targets: usize,
        commands: usize,
    },
}

impl std::fmt::Display for EpisodeOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EpisodeOutcome::Succeeded {
                targets,
                steps,
                commands,
            } => write!(
                f,
                "{targets} targets: done after {steps} steps, {commands} commands"
            ),
            EpisodeOutcome::Failed {
                targets,
                step,
                stage,
                reason,
            } => write!(
                f,
                "{targets} targets: gave up at step {step}, stage {stage} ({reason})"
            ),
            EpisodeOutcome::NotDone { targets, commands } => write!(
                f,
                "{targets} targets: not done after {MAX_STEPS} steps ({commands} commands), \
                 every answer valid"
            ),
        }
    }
}

/// Why [`run_episode`] stopped without an outcome.
enum EpisodeError {
    /// The plugin refused the request at step 0 with an invalid-request status.
    Refused(String),
    /// Anything else: an invalid answer, a command not described, another error.
    Broken(String),
}

impl std::fmt::Display for EpisodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EpisodeError::Refused(m) => write!(f, "step 0: refused the request: {m}"),
            EpisodeError::Broken(m) => f.write_str(m),
        }
    }
}

impl From<EpisodeError> for String {
    fn from(e: EpisodeError) -> String {
        e.to_string()
    }
}

/// Calls `execute` with `request` at step 0, 1, ... (the robot state
/// unchanged) until an answer is `done` or [`MAX_STEPS`] calls were made.
/// Every answer goes through the host's validation.
fn run_episode(
    instance: &mut PluginInstance,
    description: &ExecutorDescription,
    mut request: ExecuteRequest,
) -> Result<EpisodeOutcome, EpisodeError> {
    let first_observation = request.observation.clone();
    let targets = request.targets.len();
    let mut commands = 0;
    let mut asked = false;
    for step in 0..MAX_STEPS {
        request.step = step;
        if step > 0 && !description.observe_every_step && !asked {
            request.observation = None;
        } else {
            request.observation.clone_from(&first_observation);
        }
        let answer = match instance.execute_unchecked(&request) {
            Ok(answer) => answer,
            Err(ExecutionError::InvalidRequest(m)) if step == 0 => {
                return Err(EpisodeError::Refused(m));
            }
            Err(e) => return Err(EpisodeError::Broken(format!("step {step}: {e}"))),
        };
        if let Some(c) = answer
            .commands
            .iter()
            .find(|c| !description.commands.contains(&c.kind()))
        {
            return Err(EpisodeError::Broken(format!(
                "step {step}: sent a `{}` command, which the description does not list ({:?})",
                c.kind(),
                description.commands
            )));
        }
        commands += answer.commands.len();
        asked = answer.observe_next;
        if answer.done {
            return Ok(match answer.failure {
                None => EpisodeOutcome::Succeeded {
                    targets,
                    steps: step + 1,
                    commands,
                },
                Some(f) => EpisodeOutcome::Failed {
                    targets,
                    step,
                    stage: f.stage.to_string(),
                    reason: f.reason,
                },
            });
        }
    }
    Ok(EpisodeOutcome::NotDone { targets, commands })
}

fn check_description(d: &ExecutorDescription) -> Checked {
    if d.version.trim().is_empty() {
        return Err(format!("executor `{}` has an empty version", d.name));
    }
    if d.slots.is_empty() {
        return Err(format!("executor `{}` consumes no slots", d.name));
    }
    if let Some(s) = d.slots.iter().find(|s| s.kind == GeometryKind::Heatmap) {
        return Err(format!(
            "slot `{}` consumes `heatmap`; a slot consumes `point` (an OFG heatmap reaches it as its peak) or `trajectory`",
            s.slot
        ));
    }
    let slots: Vec<String> = d
        .slots
        .iter()
        .map(|s| {
            format!(
                "{}:{}{}",
                s.slot,
                s.kind,
                if s.grasp { "+grasp" } else { "" }
            )
        })
        .collect();
    let commands: Vec<&str> = d.commands.iter().map(|c| c.as_str()).collect();
    Ok(format!(
        "{} {} ({}), slots {}, commands [{}]",
        d.name,
        d.version,
        d.kind.as_str(),
        slots.join(", "),
        commands.join(", ")
    ))
}

fn expect_config_refusal<T>(result: Result<T, ExecutionError>, config: &str) -> Checked {
    match result {
        Ok(_) => Err(format!("accepted the invalid config {config}")),
        Err(ExecutionError::InvalidConfig(m)) => Ok(format!("refused {config}: {m}")),
        Err(e) => Err(format!(
            "refused {config}, but not with PVLA_STATUS_INVALID_CONFIG: {e}"
        )),
    }
}

fn expect_request_refusal<T>(result: Result<T, ExecutionError>, what: &str) -> Checked {
    match result {
        Ok(_) => Err(format!("executed a request with {what}")),
        Err(ExecutionError::InvalidRequest(m)) => Ok(format!("refused {what}: {m}")),
        Err(e) => Err(format!(
            "refused {what}, but not with PVLA_STATUS_INVALID_REQUEST: {e}"
        )),
    }
}

/// The joints of the conformance robot (a WidowX 250 s arm).
const JOINTS: [&str; 6] = [
    "waist",
    "shoulder",
    "elbow",
    "forearm_roll",
    "wrist_angle",
    "wrist_rotate",
];

/// The conformance robot: joints at zero, the tool 25 cm above the table
/// pointing down (x axis forward, y axis left: yaw 0).
pub fn conformance_robot() -> RobotState {
    RobotState {
        joint_names: JOINTS.map(String::from).to_vec(),
        positions: vec![0.0; 6],
        end_effector: Some(Pose {
            position: [0.25, 0.0, 0.25],
            // 180 degrees about x: z down, y to the right... x forward.
            orientation_xyzw: [1.0, 0.0, 0.0, 0.0],
        }),
    }
}

/// A small observation: an 8x6 gradient image, a flat depth image 0.6 m
/// away, a camera looking down at the table.
pub fn conformance_observation(robot: &RobotState) -> Observation {
    let (width, height) = (8u32, 6u32);
    let rgb = (0..width * height * 3)
        .map(|i| (i * 5 % 256) as u8)
        .collect();
    Observation {
        rgb: RgbImage {
            width,
            height,
            data: rgb,
        },
        depth: Some(DepthImage {
            width,
            height,
            data: vec![0.6; (width * height) as usize],
        }),
        camera: CameraModel::pinhole(
            (width, height),
            [6.0, 6.0],
            [3.5, 2.5],
            ([0.3, 0.0, 0.6], [1.0, 0.0, 0.0, 0.0]),
        ),
        robot: robot.clone(),
        instruction: "put the spoon on the towel".into(),
        fields: BTreeMap::from([
            ("source".to_string(), "spoon".to_string()),
            ("goal".to_string(), "towel".to_string()),
        ]),
    }
}

/// A top-down grasp at `position` (the pinch point), yaw 0, a 3 cm object on
/// a table at z = 0.
fn conformance_grasp(position: [f64; 3]) -> GraspPose {
    GraspPose {
        position,
        closing_axis: [0.0, 1.0, 0.0],
        yaw: 0.0,
        object_width_m: 0.03,
        opening_m: 0.05,
        support_z: 0.0,
        surface_z: position[2] + 0.015,
        source: GraspSource::Perception,
        object_centre: None,
    }
}

/// A step-0 request with finite, plausible targets for every slot in
/// `slots`: the first point slot arrives as an OFG heatmap (so the heatmap
/// pointer is exercised), the others as oriented points, trajectory slots
/// with 8 waypoints, slots with `grasp = true` with a grasp; positions lie
/// 2-5 cm above a table in front of the robot. With an observation and a
/// collision world holding the table.
pub fn valid_request(slots: &[ConsumedSlot]) -> Result<ExecuteRequest, String> {
    if slots.is_empty() {
        return Err("the description lists no slots to build a request for".into());
    }
    let n = slots.len() as f64;
    let mut heatmap_given = false;
    let targets = slots
        .iter()
        .enumerate()
        .map(|(i, slot)| {
            let t = (i as f64 + 0.5) / n;
            let image_point = [0.25 + 0.5 * t, 0.6];
            let position = [0.30, -0.10 + 0.20 * t, 0.05];
            let head = format!("conformance_{}", slot.kind);
            let mut target = SlotTarget {
                orientation_xyzw: Some([0.0, 0.0, 0.0, 1.0]),
                grasp: slot
                    .grasp
                    .then(|| conformance_grasp([position[0], position[1], 0.02])),
                ..SlotTarget::point(&slot.slot, &head, position, image_point)
            };
            match slot.kind {
                GeometryKind::Trajectory => {
                    target.kind = GeometryKind::Trajectory;
                    target.trajectory = Some(
                        (0..8)
                            .map(|k| [0.3 + 0.05 * k as f64, 0.6 - 0.03 * k as f64])
                            .collect(),
                    );
                }
                GeometryKind::Point | GeometryKind::Heatmap if !heatmap_given => {
                    heatmap_given = true;
                    target.kind = GeometryKind::Heatmap;
                    target.orientation_xyzw = None;
                    target.heatmap = Some(peaked_heatmap(8, 8, image_point));
                }
                GeometryKind::Point | GeometryKind::Heatmap => {}
            }
            target
        })
        .collect();
    let robot = conformance_robot();
    Ok(ExecuteRequest {
        step: 0,
        targets,
        observation: Some(conformance_observation(&robot)),
        robot,
        collision: CollisionWorld {
            source: CollisionSource::Simulator,
            obstacles: vec![SceneBox {
                name: "table".into(),
                center: [0.35, 0.0, -0.01],
                half_extents: [0.3, 0.4, 0.01],
                orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            }],
        },
    })
}

/// [`valid_request`] with every target (position, grasp, and the collision
/// world's table) moved [`UNREACHABLE_DISTANCE_M`] along x: finite and well
/// formed, but out of any tabletop arm's reach.
fn unreachable_request(slots: &[ConsumedSlot]) -> Result<ExecuteRequest, String> {
    let mut request = valid_request(slots)?;
    for target in &mut request.targets {
        target.position[0] += UNREACHABLE_DISTANCE_M;
        if let Some(grasp) = &mut target.grasp {
            grasp.position[0] += UNREACHABLE_DISTANCE_M;
        }
    }
    Ok(request)
}

/// Logits falling off with the distance to `peak` (normalized), so the
/// heatmap's peak is the target's image point.
fn peaked_heatmap(height: usize, width: usize, peak: [f64; 2]) -> Heatmap {
    let data = (0..height * width)
        .map(|i| {
            let x = (i % width) as f64 / (width - 1) as f64;
            let y = (i / width) as f64 / (height - 1) as f64;
            (-((x - peak[0]).powi(2) + (y - peak[1]).powi(2)) * 20.0) as f32
        })
        .collect();
    Heatmap {
        height,
        width,
        data,
    }
}

/// A valid request with one non-finite number put in (the heatmap, trajectory
/// or grasp is added to the last target when no slot has one), and a
/// description of what was put where.
fn non_finite_request(
    case: Case,
    slots: &[ConsumedSlot],
) -> Result<(ExecuteRequest, String), String> {
    let mut request = valid_request(slots)?;
    let pick = |request: &mut ExecuteRequest, has: fn(&SlotTarget) -> bool| -> usize {
        request
            .targets
            .iter()
            .position(has)
            .unwrap_or(request.targets.len() - 1)
    };
    let index = match case {
        Case::ExecuteNanHeatmap => pick(&mut request, |t| t.heatmap.is_some()),
        Case::ExecuteNanWaypoint => pick(&mut request, |t| t.trajectory.is_some()),
        Case::ExecuteNanGrasp => pick(&mut request, |t| t.grasp.is_some()),
        _ => request.targets.len() - 1,
    };
    let target = &mut request.targets[index];
    let slot = target.slot.clone();
    let what = match case {
        Case::ExecuteNanPosition => {
            target.position[0] = f64::NAN;
            "position[0] = NaN"
        }
        Case::ExecuteInfinitePosition => {
            target.position[2] = f64::INFINITY;
            "position[2] = inf"
        }
        Case::ExecuteNanImagePoint => {
            target.image_point[1] = f64::NAN;
            "image_point[1] = NaN"
        }
        Case::ExecuteInfiniteOrientation => {
            target.orientation_xyzw = Some([0.0, 0.0, f64::NEG_INFINITY, 1.0]);
            "orientation_xyzw[2] = -inf"
        }
        Case::ExecuteNanHeatmap => {
            let point = target.image_point;
            let heatmap = target
                .heatmap
                .get_or_insert_with(|| peaked_heatmap(8, 8, point));
            heatmap.data[9] = f32::NAN;
            "heatmap value 9 (row 1, column 1) = NaN"
        }
        Case::ExecuteNanWaypoint => {
            let waypoints = target
                .trajectory
                .get_or_insert_with(|| vec![[0.4, 0.5], [0.5, 0.5]]);
            waypoints[1][0] = f64::NAN;
            "trajectory[1][0] = NaN"
        }
        Case::ExecuteNanGrasp => {
            let position = target.position;
            let grasp = target
                .grasp
                .get_or_insert_with(|| conformance_grasp(position));
            grasp.yaw = f64::NAN;
            "grasp.yaw = NaN"
        }
        other => unreachable!("{} is not a non-finite case", other.name()),
    };
    Ok((request, format!("slot `{slot}` {what}")))
}

/// The calls the world cases make, on a library's world through the C ABI
/// or on a world served over a transport.
trait WorldUnderTest {
    fn describe_now(&mut self) -> Result<WorldDescription, ExecutionError>;
    fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutionError>;
    fn observe(&mut self) -> Result<Observation, ExecutionError>;
    /// Sends `command` without the host's checks (what is under test is
    /// whether the world refuses it).
    fn apply_unchecked(&mut self, command: &WorldCommand) -> Result<ApplyReport, ExecutionError>;
    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError>;
}

impl WorldUnderTest for WorldInstance {
    fn describe_now(&mut self) -> Result<WorldDescription, ExecutionError> {
        self.describe()
    }
    fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutionError> {
        WorldInstance::reset(self, episode)
    }
    fn observe(&mut self) -> Result<Observation, ExecutionError> {
        WorldInstance::observe(self)
    }
    fn apply_unchecked(&mut self, command: &WorldCommand) -> Result<ApplyReport, ExecutionError> {
        WorldInstance::apply_unchecked(self, command)
    }
    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError> {
        WorldInstance::evaluate(self)
    }
}

impl WorldUnderTest for pvla_remote::RemoteWorld {
    fn describe_now(&mut self) -> Result<WorldDescription, ExecutionError> {
        self.fetch_description()
    }
    fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutionError> {
        pvla_execution::World::reset(self, episode)
    }
    fn observe(&mut self) -> Result<Observation, ExecutionError> {
        pvla_execution::World::observe(self)
    }
    fn apply_unchecked(&mut self, command: &WorldCommand) -> Result<ApplyReport, ExecutionError> {
        pvla_remote::RemoteWorld::apply_unchecked(self, command)
    }
    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError> {
        pvla_execution::World::evaluate(self)
    }
}

fn check_world(case: Case, options: &ConformanceOptions) -> Checked {
    let library = WorldLibrary::load(&options.plugin, options.sha256.as_deref())
        .map_err(|e| e.to_string())?;
    let config = options.config_for(PluginKind::World);
    let config_text = config.to_string();
    let create = || {
        library
            .instantiate(&config_text)
            .map_err(|e| format!("create failed: {e}"))
    };
    match case {
        Case::WorldAbiVersion => Ok(format!(
            "plugin world ABI {}, host world ABI {}; sha256 {}",
            library.abi_version(),
            abi::PVLA_WORLD_ABI_VERSION,
            library.sha256()
        )),
        Case::WorldCreateNonObjectConfig => expect_config_refusal(library.instantiate("[]"), "[]"),
        Case::WorldCreateUnknownKey => check_unknown_key(config, |text| library.instantiate(text)),
        other => check_world_calls(other, create),
    }
}

/// The cases that only call the world (no ABI, no config), on a world
/// `create` makes afresh for each case.
fn check_world_calls<W: WorldUnderTest>(
    case: Case,
    create: impl Fn() -> Result<W, String>,
) -> Checked {
    let ready = || -> Result<(W, WorldDescription, Observation), String> {
        let mut world = create()?;
        let description = world
            .describe_now()
            .map_err(|e| format!("describe failed: {e}"))?;
        let episode = first_episode(&description)?;
        let observation = world
            .reset(&episode)
            .map_err(|e| format!("reset to {}#0 failed: {e}", episode.task))?;
        Ok((world, description, observation))
    };
    match case {
        Case::WorldDescribe => {
            let d = create()?.describe_now().map_err(|e| e.to_string())?;
            check_world_description(&d)
        }
        Case::WorldReset => {
            let (_, description, observation) = ready()?;
            Ok(format!(
                "{}#0: {}",
                description.tasks[0],
                describe_observation(&observation)
            ))
        }
        Case::WorldObserve => {
            let (mut world, _, _) = ready()?;
            let observation = world.observe().map_err(|e| e.to_string())?;
            Ok(describe_observation(&observation))
        }
        Case::WorldApplyEachCommand => {
            let (mut world, description, observation) = ready()?;
            let mut done = Vec::new();
            for &kind in &description.commands {
                let command = small_command(kind, &description, &observation.robot)?;
                let report = world
                    .apply_unchecked(&command)
                    .map_err(|e| format!("apply {kind}: {e}"))?;
                done.push(format!("{kind} (t = {:.3} s)", report.time_s));
                if report.episode_over {
                    break;
                }
            }
            Ok(format!("applied {}", done.join(", ")))
        }
        Case::WorldApplyRefused => {
            let (mut world, description, observation) = ready()?;
            let kind = description.commands[0];
            let (bad, what) = nan_command(kind, &description, &observation.robot)?;
            match world.apply_unchecked(&bad) {
                Ok(_) => return Err(format!("applied a {kind} command with {what}")),
                Err(e) if refused_as_invalid(&e) => {}
                Err(e) => {
                    return Err(format!(
                        "refused a {kind} command with {what}, but not as an invalid request: {e}"
                    ));
                }
            }
            let good = small_command(kind, &description, &observation.robot)?;
            world
                .apply_unchecked(&good)
                .map_err(|e| format!("refused {what}, then failed a valid {kind}: {e}"))?;
            Ok(format!(
                "refused a {kind} command with {what}, then applied a valid one"
            ))
        }
        Case::WorldEvaluate => {
            let (mut world, description, _) = ready()?;
            let evaluation = world.evaluate().map_err(|e| e.to_string())?;
            match evaluation.failure {
                None => Err(format!(
                    "evaluate right after reset to {}#0, with nothing done, reports a success \
                     (t = {:.3} s)",
                    description.tasks[0], evaluation.time_s
                )),
                Some(f) => Ok(format!(
                    "nothing done: not a success, stage {} ({})",
                    f.stage, f.reason
                )),
            }
        }
        Case::WorldDestroy => {
            let (mut world, description, observation) = ready()?;
            let command = small_command(description.commands[0], &description, &observation.robot)?;
            world.apply_unchecked(&command).map_err(|e| e.to_string())?;
            world.evaluate().map_err(|e| e.to_string())?;
            drop(world);
            Ok("destroyed after reset, apply and evaluate".into())
        }
        other => Err(format!("{} is not a world case", other.name())),
    }
}

/// The world cases a world served over a transport gets: every call case
/// (creating, configuring and destroying it are the server's business).
pub const REMOTE_WORLD: [Case; 6] = [
    Case::WorldDescribe,
    Case::WorldReset,
    Case::WorldObserve,
    Case::WorldApplyEachCommand,
    Case::WorldApplyRefused,
    Case::WorldEvaluate,
];

/// Runs [`REMOTE_WORLD`] on the world served on `key` (`pvla/world/<name>`)
/// over `transport`, each case with a client of its own whose calls wait at
/// most `timeout`. When the world does not answer `describe`, the other
/// cases are reported as failed without being run.
pub fn run_remote_world_suite(
    key: &str,
    transport: &std::sync::Arc<pvla_remote::BlockingTransport>,
    timeout: Duration,
) -> ConformanceReport {
    let create = || {
        pvla_remote::RemoteWorld::over(transport.clone(), key, timeout)
            .map_err(|e| format!("cannot reach `{key}`: {e}"))
    };
    let run = |case: Case| {
        let (verdict, detail) = match check_world_calls(case, create) {
            Ok(detail) => (Verdict::Pass, detail),
            Err(detail) => (Verdict::Fail, detail),
        };
        CaseResult {
            case,
            verdict,
            detail,
        }
    };
    ConformanceReport {
        target: key.to_string(),
        results: run_gated(
            &REMOTE_WORLD,
            run,
            "not run: the world did not answer `describe`",
        ),
    }
}

/// Runs `cases` in order; when the first fails (the plugin did not load, the
/// world did not answer), the rest are reported as failed with `why_not`
/// instead of being run.
fn run_gated(
    cases: &[Case],
    mut run: impl FnMut(Case) -> CaseResult,
    why_not: &str,
) -> Vec<CaseResult> {
    let Some((&first, rest)) = cases.split_first() else {
        return Vec::new();
    };
    let first = run(first);
    let gate_open = first.ok();
    let mut results = vec![first];
    results.extend(rest.iter().map(|&case| {
        if gate_open {
            run(case)
        } else {
            CaseResult::failed(case, why_not)
        }
    }));
    results
}

fn first_episode(description: &WorldDescription) -> Result<EpisodeSpec, String> {
    let task = description
        .tasks
        .first()
        .ok_or_else(|| format!("world `{}` describes no tasks", description.name))?;
    if description.commands.is_empty() {
        return Err(format!("world `{}` accepts no commands", description.name));
    }
    Ok(EpisodeSpec {
        task: task.clone(),
        episode: 0,
        seed: None,
    })
}

fn check_world_description(d: &WorldDescription) -> Checked {
    if d.version.trim().is_empty() {
        return Err(format!("world `{}` has an empty version", d.name));
    }
    first_episode(d)?;
    if !(d.control_hz.is_finite() && d.control_hz > 0.0) {
        return Err(format!(
            "world `{}` control_hz is {}, must be finite and > 0",
            d.name, d.control_hz
        ));
    }
    let commands: Vec<&str> = d.commands.iter().map(|c| c.as_str()).collect();
    Ok(format!(
        "{} {}: {} tasks, commands [{}], robot {}, {} Hz",
        d.name,
        d.version,
        d.tasks.len(),
        commands.join(", "),
        d.robot,
        d.control_hz
    ))
}

fn describe_observation(o: &Observation) -> String {
    format!(
        "{}x{} rgb{}, {} joints{}, instruction {:?}",
        o.rgb.width,
        o.rgb.height,
        o.depth.as_ref().map_or(String::new(), |d| format!(
            ", {}x{} depth",
            d.width, d.height
        )),
        o.robot.joint_names.len(),
        if o.robot.end_effector.is_some() {
            ", end effector"
        } else {
            ""
        },
        o.instruction
    )
}

/// The world's arm joints with their current positions from `robot`.
fn arm_positions(
    description: &WorldDescription,
    robot: &RobotState,
) -> Result<(Vec<String>, Vec<f64>), String> {
    let positions = description
        .joint_names
        .iter()
        .map(|name| {
            robot
                .joint_names
                .iter()
                .position(|n| n == name)
                .map(|i| robot.positions[i])
                .ok_or_else(|| format!("the robot state has no joint `{name}` the world describes"))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((description.joint_names.clone(), positions))
}

/// Whether `e` refuses a request as invalid: in process or through a plugin
/// an [`ExecutionError::InvalidRequest`], from a world served over a
/// transport its `invalid_request` error reply (which the client carries as
/// [`ExecutionError::Remote`], the server's message after the kind).
fn refused_as_invalid(e: &ExecutionError) -> bool {
    match e {
        ExecutionError::InvalidRequest(_) => true,
        ExecutionError::Remote { message, .. } => {
            message.starts_with(&format!("{}:", pvla_transport::ErrorKind::InvalidRequest))
        }
        _ => false,
    }
}

/// A small valid command of `kind`: hold the current joints for two rows, open
/// the gripper, one zero end-effector delta, one zero joint velocity.
fn small_command(
    kind: CommandKind,
    description: &WorldDescription,
    robot: &RobotState,
) -> Result<WorldCommand, String> {
    let rate_hz = description.control_hz;
    Ok(match kind {
        CommandKind::JointTrajectory => {
            let (joint_names, positions) = arm_positions(description, robot)?;
            WorldCommand::JointTrajectory(JointTrajectory {
                joint_names,
                dt: 1.0 / rate_hz,
                positions: vec![positions.clone(), positions],
            })
        }
        CommandKind::Gripper => WorldCommand::Gripper(GripperCommand {
            action: GripperAction::Open,
            force_limit_n: None,
            opening_m: None,
        }),
        CommandKind::EndEffectorDeltas => WorldCommand::EndEffectorDeltas(EndEffectorDeltas {
            rate_hz,
            actions: vec![[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]],
        }),
        CommandKind::JointVelocities => WorldCommand::JointVelocities(JointVelocities {
            rate_hz,
            joint_names: description.joint_names.clone(),
            velocities: vec![vec![0.0; description.joint_names.len()]],
            gripper: vec![1.0],
        }),
    })
}

/// A command of `kind` holding a NaN, and where.
fn nan_command(
    kind: CommandKind,
    description: &WorldDescription,
    robot: &RobotState,
) -> Result<(WorldCommand, String), String> {
    let mut command = small_command(kind, description, robot)?;
    let what = match &mut command {
        WorldCommand::JointTrajectory(t) => {
            if let Some(v) = t.positions[1].first_mut() {
                *v = f64::NAN;
            } else {
                t.dt = f64::NAN;
            }
            "a NaN position in row 1"
        }
        WorldCommand::Gripper(g) => {
            g.force_limit_n = Some(f64::NAN);
            "force_limit_n = NaN"
        }
        WorldCommand::EndEffectorDeltas(d) => {
            d.actions[0][2] = f64::NAN;
            "dz = NaN"
        }
        WorldCommand::JointVelocities(j) => {
            j.gripper[0] = f64::NAN;
            "gripper = NaN"
        }
    };
    Ok((command, what.into()))
}

/// Runs each case in a child process: `program args... --case <name>`,
/// which must print the case's [`CaseResult`] as JSON on the last line of
/// its standard output (as `pvla plugin run-case` does). A child that dies
/// from a signal, exits without a result or outlives `timeout` (it is then
/// killed) is a failed case.
#[derive(Debug, Clone)]
pub struct SubprocessRunner {
    pub program: PathBuf,
    pub args: Vec<OsString>,
    pub timeout: Duration,
}

impl SubprocessRunner {
    pub fn run(&self, case: Case) -> CaseResult {
        let fail = |detail: String| CaseResult::failed(case, detail);
        let child = Command::new(&self.program)
            .args(&self.args)
            .arg("--case")
            .arg(case.name())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn();
        let mut child = match child {
            Ok(child) => child,
            Err(e) => return fail(format!("cannot start {}: {e}", self.program.display())),
        };
        // Drain both pipes on threads so a chatty plugin cannot block on a
        // full pipe while we wait for it.
        let drain = |pipe: Option<Box<dyn Read + Send>>| {
            std::thread::spawn(move || {
                let mut text = String::new();
                if let Some(mut pipe) = pipe {
                    // A read error leaves what was read so far, which is all
                    // there is to report.
                    let _ = pipe.read_to_string(&mut text);
                }
                text
            })
        };
        let stdout = drain(
            child
                .stdout
                .take()
                .map(|p| Box::new(p) as Box<dyn Read + Send>),
        );
        let stderr = drain(
            child
                .stderr
                .take()
                .map(|p| Box::new(p) as Box<dyn Read + Send>),
        );
        let started = Instant::now();
        let status = loop {
            match child.try_wait() {
                Ok(Some(status)) => break Ok(status),
                Ok(None) if started.elapsed() >= self.timeout => {
                    // The child may exit on its own between the check and the kill.
                    let _ = child.kill();
                    let _ = child.wait();
                    break Err(format!(
                        "timed out after {:.0} s and was killed",
                        self.timeout.as_secs_f64()
                    ));
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(5)),
                Err(e) => break Err(format!("cannot wait for the case's process: {e}")),
            }
        };
        let stdout = stdout.join().unwrap_or_default();
        let stderr = stderr.join().unwrap_or_default();
        let stderr_tail = tail(&stderr, 3);
        let status = match status {
            Ok(status) => status,
            Err(detail) => return fail(format!("{detail}{stderr_tail}")),
        };
        let reported = stdout
            .lines()
            .last()
            .and_then(|line| serde_json::from_str::<CaseResult>(line).ok());
        match reported {
            Some(result) if result.case == case => result,
            _ => {
                use std::os::unix::process::ExitStatusExt;
                let how = match (status.code(), status.signal()) {
                    (_, Some(signal)) => format!("crashed: killed by signal {signal}"),
                    (Some(code), None) => format!("exited with status {code} without a result"),
                    (None, None) => format!("ended without a result ({status})"),
                };
                fail(format!("{how}{stderr_tail}"))
            }
        }
    }
}

fn tail(text: &str, lines: usize) -> String {
    let kept: Vec<&str> = text.lines().rev().take(lines).collect();
    if kept.is_empty() {
        String::new()
    } else {
        let kept: Vec<&str> = kept.into_iter().rev().collect();
        format!("; stderr: {}", kept.join(" | "))
    }
}
