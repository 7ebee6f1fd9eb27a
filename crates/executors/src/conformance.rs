//! The plugin conformance suite behind `pvla plugin check`.
//!
//! Each [`Case`] is self-contained: it loads the plugin, creates its own
//! executor and destroys it, so cases can run in any order and each one can
//! run in a process of its own. [`run_suite`] takes the runner as a
//! closure: [`run_case`] runs a case in this process, [`SubprocessRunner`]
//! runs each case in a child process, so that a plugin that crashes or hangs
//! on bad input is reported as a failed case instead of taking the checker
//! down with it.
//!
//! The NaN / infinity cases send their requests without the host's own
//! checks, because what is under test is whether the plugin refuses them.

use std::ffi::OsString;
use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pvla_contracts::{
    ConsumedSlot, EpisodeSpec, ExecuteRequest, ExecutorDescription, GeometryKind, Heatmap,
    RobotState, Scene, SceneBox, SlotTarget,
};
use serde::{Deserialize, Serialize};

use crate::host::{PluginInstance, PluginLibrary};
use crate::{ExecutorError, abi};

/// The key the unknown-key case adds to the config; no plugin should know it.
pub const UNKNOWN_CONFIG_KEY: &str = "pvla_conformance_unknown_key";

/// One conformance check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Case {
    /// The library loads, exports both symbols, and speaks this host's ABI version.
    AbiVersion,
    /// `create` with the given config succeeds and `describe` returns a valid description.
    Describe,
    /// `create` with `{}` returns an executor or an error, without crashing.
    CreateEmptyConfig,
    /// `create` with a config that is not an object (`[]`) is refused.
    CreateNonObjectConfig,
    /// `create` with the given config plus an unknown key is refused.
    CreateUnknownKey,
    /// `reset` returns a valid `EpisodeStart`.
    Reset,
    /// `execute` with finite targets for every described slot returns a valid outcome.
    ExecuteValid,
    /// `execute` with a NaN position is refused.
    ExecuteNanPosition,
    /// `execute` with an infinite position is refused.
    ExecuteInfinitePosition,
    /// `execute` with a NaN image point is refused.
    ExecuteNanImagePoint,
    /// `execute` with an infinite orientation component is refused.
    ExecuteInfiniteOrientation,
    /// After refusing a NaN request, the same executor still executes a valid one.
    ExecuteAfterRefusal,
    /// `destroy` after use returns.
    Destroy,
}

impl Case {
    pub const ALL: [Case; 13] = [
        Case::AbiVersion,
        Case::Describe,
        Case::CreateEmptyConfig,
        Case::CreateNonObjectConfig,
        Case::CreateUnknownKey,
        Case::Reset,
        Case::ExecuteValid,
        Case::ExecuteNanPosition,
        Case::ExecuteInfinitePosition,
        Case::ExecuteNanImagePoint,
        Case::ExecuteInfiniteOrientation,
        Case::ExecuteAfterRefusal,
        Case::Destroy,
    ];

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
            Case::ExecuteNanPosition => "execute_nan_position",
            Case::ExecuteInfinitePosition => "execute_infinite_position",
            Case::ExecuteNanImagePoint => "execute_nan_image_point",
            Case::ExecuteInfiniteOrientation => "execute_infinite_orientation",
            Case::ExecuteAfterRefusal => "execute_after_refusal",
            Case::Destroy => "destroy",
        }
    }

    /// The case called `name`; the error lists the known names.
    pub fn from_name(name: &str) -> Result<Case, ExecutorError> {
        Case::ALL
            .into_iter()
            .find(|c| c.name() == name)
            .ok_or_else(|| {
                ExecutorError::InvalidRequest(format!(
                    "unknown conformance case `{name}` (known: {})",
                    Case::ALL.map(Case::name).join(", ")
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
    /// A config the plugin accepts (a JSON object).
    pub config: serde_json::Value,
    /// The episode `reset` is called with.
    pub episode: EpisodeSpec,
}

/// The result of one case.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseResult {
    pub case: Case,
    pub passed: bool,
    pub detail: String,
}

/// The results of a suite, in [`Case::ALL`] order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConformanceReport {
    pub plugin: PathBuf,
    pub results: Vec<CaseResult>,
}

impl ConformanceReport {
    pub fn passed(&self) -> bool {
        self.results.iter().all(|r| r.passed)
    }

    pub fn failures(&self) -> usize {
        self.results.iter().filter(|r| !r.passed).count()
    }

    /// The results as an aligned text table, one case a line.
    pub fn table(&self) -> String {
        let width = Case::ALL.iter().map(|c| c.name().len()).max().unwrap_or(0);
        let mut out = format!("{:width$}  result  detail\n", "case");
        for r in &self.results {
            let verdict = if r.passed { "pass" } else { "FAIL" };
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

/// Runs every case with `runner`. When the library does not load at all,
/// the other cases are reported as failed without being run.
pub fn run_suite(
    options: &ConformanceOptions,
    mut runner: impl FnMut(Case) -> CaseResult,
) -> ConformanceReport {
    let mut results = vec![runner(Case::AbiVersion)];
    let loaded = results[0].passed;
    for case in Case::ALL.into_iter().skip(1) {
        results.push(if loaded {
            runner(case)
        } else {
            CaseResult {
                case,
                passed: false,
                detail: "not run: the plugin did not load".into(),
            }
        });
    }
    ConformanceReport {
        plugin: options.plugin.clone(),
        results,
    }
}

/// Runs one case in this process.
pub fn run_case(case: Case, options: &ConformanceOptions) -> CaseResult {
    let (passed, detail) = match check(case, options) {
        Ok(detail) => (true, detail),
        Err(detail) => (false, detail),
    };
    CaseResult {
        case,
        passed,
        detail,
    }
}

type Checked = Result<String, String>;

fn check(case: Case, options: &ConformanceOptions) -> Checked {
    let library = PluginLibrary::load(&options.plugin, options.sha256.as_deref())
        .map_err(|e| e.to_string())?;
    let config = options.config.to_string();
    let create = || {
        library
            .instantiate(&config)
            .map_err(|e| format!("create failed: {e}"))
    };
    let ready = || -> Result<(PluginInstance, ExecutorDescription), String> {
        let mut instance = create()?;
        let description = instance
            .describe()
            .map_err(|e| format!("describe failed: {e}"))?;
        instance
            .reset(&options.episode)
            .map_err(|e| format!("reset failed: {e}"))?;
        Ok((instance, description))
    };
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
            Err(e @ ExecutorError::PluginProtocol { .. }) => Err(e.to_string()),
            Err(e) => Ok(format!("refused `{{}}`: {e}")),
        },
        Case::CreateNonObjectConfig => expect_config_refusal(library.instantiate("[]"), "[]"),
        Case::CreateUnknownKey => {
            let mut object = options.config.as_object().cloned().ok_or_else(|| {
                format!(
                    "the config to check with is not an object: {}",
                    options.config
                )
            })?;
            object.insert(UNKNOWN_CONFIG_KEY.into(), serde_json::Value::Bool(true));
            let text = serde_json::Value::Object(object).to_string();
            expect_config_refusal(library.instantiate(&text), &text)
        }
        Case::Reset => {
            let mut instance = create()?;
            let start = instance
                .reset(&options.episode)
                .map_err(|e| e.to_string())?;
            Ok(format!(
                "episode {}#{}: {} obstacles{}",
                options.episode.task,
                options.episode.episode,
                start.scene.obstacles.len(),
                if start.observation.is_some() {
                    ", with an observation"
                } else {
                    ""
                }
            ))
        }
        Case::ExecuteValid => {
            let (mut instance, description) = ready()?;
            let request = valid_request(&description.slots)?;
            let outcome = instance
                .execute_unchecked(&request)
                .map_err(|e| e.to_string())?;
            Ok(match outcome.failure {
                None => format!("{} targets: success", request.targets.len()),
                Some(f) => format!(
                    "{} targets: failed at stage {} ({})",
                    request.targets.len(),
                    f.stage,
                    f.reason
                ),
            })
        }
        Case::ExecuteNanPosition
        | Case::ExecuteInfinitePosition
        | Case::ExecuteNanImagePoint
        | Case::ExecuteInfiniteOrientation => {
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
    }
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
        .map(|s| format!("{}:{}", s.slot, s.kind))
        .collect();
    Ok(format!(
        "{} {}, slots {}",
        d.name,
        d.version,
        slots.join(", ")
    ))
}

fn expect_config_refusal<T>(result: Result<T, ExecutorError>, config: &str) -> Checked {
    match result {
        Ok(_) => Err(format!("accepted the invalid config {config}")),
        Err(ExecutorError::InvalidConfig(m)) => Ok(format!("refused {config}: {m}")),
        Err(e) => Err(format!(
            "refused {config}, but not with PVLA_STATUS_INVALID_CONFIG: {e}"
        )),
    }
}

fn expect_request_refusal<T>(result: Result<T, ExecutorError>, what: &str) -> Checked {
    match result {
        Ok(_) => Err(format!("executed a request with {what}")),
        Err(ExecutorError::InvalidRequest(m)) => Ok(format!("refused {what}: {m}")),
        Err(e) => Err(format!(
            "refused {what}, but not with PVLA_STATUS_INVALID_REQUEST: {e}"
        )),
    }
}

/// A request with finite, plausible targets for every slot in `slots`: the
/// first point slot arrives as an OFG heatmap (so the heatmap pointer is
/// exercised), the others as oriented points, trajectory slots with 8
/// waypoints; positions lie 5 cm above a table in front of the robot.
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
            let mut target = SlotTarget {
                slot: slot.slot.clone(),
                head: format!("conformance_{}", slot.kind),
                kind: GeometryKind::Point,
                position: [0.30, -0.10 + 0.20 * t, 0.05],
                orientation_xyzw: Some([0.0, 0.0, 0.0, 1.0]),
                image_point,
                heatmap: None,
                trajectory: None,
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
    Ok(ExecuteRequest {
        targets,
        robot: RobotState {
            joint_names: [
                "waist",
                "shoulder",
                "elbow",
                "forearm_roll",
                "wrist_angle",
                "wrist_rotate",
            ]
            .map(String::from)
            .to_vec(),
            positions: vec![0.0; 6],
        },
        scene: Scene {
            obstacles: vec![SceneBox {
                name: "table".into(),
                center: [0.35, 0.0, -0.01],
                half_extents: [0.3, 0.4, 0.01],
                orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            }],
        },
    })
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

/// A valid request with one non-finite number put in the last target, and a
/// description of what was put where.
fn non_finite_request(
    case: Case,
    slots: &[ConsumedSlot],
) -> Result<(ExecuteRequest, String), String> {
    let mut request = valid_request(slots)?;
    let target = request
        .targets
        .last_mut()
        .expect("valid_request has a target per slot");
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
        other => unreachable!("{} is not a non-finite case", other.name()),
    };
    Ok((request, format!("slot `{slot}` {what}")))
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
        let fail = |detail: String| CaseResult {
            case,
            passed: false,
            detail,
        };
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
