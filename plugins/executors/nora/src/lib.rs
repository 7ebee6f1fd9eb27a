//! NORA-1.5 as a Pointing-VLA policy executor.
//!
//! NORA-1.5 (`declare-lab/nora-1.5`, a Qwen2.5-VL-3B backbone with a flow
//! matching action expert) is Python and GPU-bound, so it runs in the NORA
//! sidecar (`plugins/executors/nora/sidecar.py`), which serves the remote executor
//! protocol of `pvla-executors` over Zenoh on `pvla/executor/<name>`. The
//! built-in executor `nora` here reaches it and owns the unnormalization:
//!
//! - the sidecar's description says which actions its replies carry, in a
//!   capability: `actions:normalized` (NORA's `sample_actions` output as it
//!   is, in [-1, 1]) or `actions:unnormalized` (metres, radians, gripper
//!   0 close / 1 open);
//! - normalized rows are unnormalized here with the q01/q99 statistics of
//!   the pipeline's `statistics` file under `unnorm_key` (NORA's
//!   `norm_stats.json`, `bridge_orig` for the WidowX):
//!   `0.5 * (x + 1) * (q99 - q01) + q01` per dimension where the mask is
//!   true, the value as it is where it is false ([`Statistics`]).
//!
//! The sidecar is first reached at the first episode, so `pvla check` needs
//! none running. A sidecar that does not answer is
//! [`ExecutionError::Unreachable`]: the runner records the episode as
//! "executor unreachable" and goes on; the next episode connects again, so
//! a restarted sidecar is used as soon as it is back.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use pvla_execution::{BuiltinExecutor, ExecutionError, Executor, FromConfig};
use pvla_interface::{
    Command, CommandKind, ConsumedSlot, EpisodeSpec, ExecuteRequest, ExecuteStep,
    ExecutorDescription, ExecutorKind,
};
use pvla_remote::{BlockingTransport, RemoteExecutor, TransportConfig};
use pvla_transport::{Backend, LcmConfig, ZenohConfig};
use serde_json::Value as Json;

/// Executor name in the built-in registry.
pub const NAME: &str = "nora";
/// Where the sidecar serves by default.
pub const DEFAULT_KEY: &str = "pvla/executor/nora";
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7461";
/// The capabilities a sidecar states for the actions of its replies.
pub const NORMALIZED: &str = "actions:normalized";
pub const UNNORMALIZED: &str = "actions:unnormalized";

/// Errors reading action statistics.
#[derive(Debug, thiserror::Error)]
pub enum NoraError {
    #[error("action statistics {path}: {message}")]
    Statistics { path: PathBuf, message: String },
}

/// NORA's per-dimension action statistics for one dataset key.
#[derive(Debug, Clone, PartialEq)]
pub struct Statistics {
    pub q01: Vec<f64>,
    pub q99: Vec<f64>,
    /// Which dimensions were normalized (absent in the file: all).
    pub mask: Vec<bool>,
}

impl Statistics {
    /// `<key>.action.{q01, q99, mask?}` of a `norm_stats.json`.
    pub fn load(path: &Path, key: &str) -> Result<Statistics, NoraError> {
        let bad = |message: String| NoraError::Statistics {
            path: path.to_path_buf(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let json: Json = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        let keys = json
            .as_object()
            .map(|t| t.keys().cloned().collect::<Vec<_>>().join(", "))
            .unwrap_or_default();
        let action = json
            .get(key)
            .ok_or_else(|| bad(format!("no key `{key}` (it has {keys})")))?
            .get("action")
            .ok_or_else(|| bad(format!("`{key}` has no `action` statistics")))?;
        let reals = |name: &str| -> Result<Vec<f64>, NoraError> {
            action
                .get(name)
                .and_then(Json::as_array)
                .ok_or_else(|| bad(format!("`{key}.action.{name}` is not a list")))?
                .iter()
                .map(|v| {
                    v.as_f64()
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| bad(format!("`{key}.action.{name}` holds {v}")))
                })
                .collect()
        };
        let (q01, q99) = (reals("q01")?, reals("q99")?);
        let mask = match action.get("mask") {
            None => vec![true; q01.len()],
            Some(m) => m
                .as_array()
                .ok_or_else(|| bad(format!("`{key}.action.mask` is not a list")))?
                .iter()
                .map(|v| {
                    v.as_bool()
                        .ok_or_else(|| bad(format!("`{key}.action.mask` holds {v}")))
                })
                .collect::<Result<_, _>>()?,
        };
        if q01.len() != 7 || q99.len() != 7 || mask.len() != 7 {
            return Err(bad(format!(
                "`{key}.action` has {} q01, {} q99 and {} mask values; a Bridge action has 7",
                q01.len(),
                q99.len(),
                mask.len()
            )));
        }
        Ok(Statistics { q01, q99, mask })
    }

    /// One normalized row in world units.
    pub fn unnormalize(&self, row: &[f64; 7]) -> [f64; 7] {
        std::array::from_fn(|i| {
            if self.mask[i] {
                0.5 * (row[i] + 1.0) * (self.q99[i] - self.q01[i]) + self.q01[i]
            } else {
                row[i]
            }
        })
    }
}

/// The `[executor.config]` of `nora`.
#[derive(Debug, Clone, PartialEq)]
pub struct NoraConfig {
    /// Where the sidecar serves (`pvla/executor/<name>`).
    pub key: String,
    pub zenoh: ZenohConfig,
    /// Each call (a 3B model's inference), and the first `describe`.
    pub timeout: Duration,
    /// `statistics` and `unnorm_key`: read when given, needed when the
    /// sidecar sends normalized actions.
    pub statistics: Option<(PathBuf, String, Statistics)>,
}

const KEYS: &[&str] = &["key", "connect", "timeout_ms", "statistics", "unnorm_key"];

impl NoraConfig {
    /// Every key optional, unknown keys refused by name. `statistics` is a
    /// path relative to the working directory of `pvla` (the table reaches
    /// the executor as it is written), read here so that `pvla check`
    /// reports a bad file.
    pub fn from_json(config: &Json) -> Result<NoraConfig, ExecutionError> {
        let invalid = |m: String| ExecutionError::InvalidConfig(format!("{NAME} config: {m}"));
        let empty = serde_json::Map::new();
        let table = match config {
            Json::Null => &empty,
            Json::Object(t) => t,
            other => return Err(invalid(format!("must be a table, got {other}"))),
        };
        if let Some(k) = table.keys().find(|k| !KEYS.contains(&k.as_str())) {
            return Err(invalid(format!(
                "unknown key `{k}` (known: {})",
                KEYS.join(", ")
            )));
        }
        let string = |k: &str| -> Result<Option<String>, ExecutionError> {
            match table.get(k) {
                None => Ok(None),
                Some(Json::String(s)) => Ok(Some(s.clone())),
                Some(v) => Err(invalid(format!("`{k}` must be a string, got {v}"))),
            }
        };
        let key = string("key")?.unwrap_or_else(|| DEFAULT_KEY.into());
        pvla_remote::check_key(&key).map_err(|e| invalid(format!("`key`: {e}")))?;
        let connect = match table.get("connect") {
            None => vec![DEFAULT_ENDPOINT.to_string()],
            Some(Json::Array(items)) if !items.is_empty() => items
                .iter()
                .map(|i| {
                    i.as_str().map(str::to_string).ok_or_else(|| {
                        invalid(format!(
                            "`connect` must be a list of endpoint strings, got {i}"
                        ))
                    })
                })
                .collect::<Result<_, _>>()?,
            Some(v) => {
                return Err(invalid(format!(
                    "`connect` must be a non-empty list of endpoint strings, got {v}"
                )));
            }
        };
        let timeout = match table.get("timeout_ms") {
            None => Duration::from_millis(30_000),
            Some(v) => v
                .as_u64()
                .filter(|ms| *ms > 0)
                .map(Duration::from_millis)
                .ok_or_else(|| {
                    invalid(format!("`timeout_ms` must be a positive integer, got {v}"))
                })?,
        };
        let unnorm_key = string("unnorm_key")?;
        let statistics = match string("statistics")? {
            None if unnorm_key.is_some() => {
                return Err(invalid("`unnorm_key` is given without `statistics`".into()));
            }
            None => None,
            Some(path) => {
                let path = PathBuf::from(path);
                let key = unnorm_key.unwrap_or_else(|| "bridge_orig".into());
                let stats = Statistics::load(&path, &key).map_err(|e| invalid(e.to_string()))?;
                Some((path, key, stats))
            }
        };
        Ok(NoraConfig {
            key,
            zenoh: ZenohConfig {
                listen: Vec::new(),
                connect,
                config_file: None,
                multicast_scouting: false,
            },
            timeout,
            statistics,
        })
    }
}

/// What the connected sidecar sends.
struct Connected {
    remote: RemoteExecutor,
    /// `Some` when its actions are normalized: the statistics to apply.
    unnormalize: Option<Statistics>,
}

/// The executor.
pub struct NoraExecutor {
    config: NoraConfig,
    transport: Option<Arc<BlockingTransport>>,
    sidecar: Option<Connected>,
}

impl NoraExecutor {
    pub fn new(config: NoraConfig) -> NoraExecutor {
        NoraExecutor {
            config,
            transport: None,
            sidecar: None,
        }
    }

    /// Reaches the sidecar and reads what its actions are.
    fn connect(&mut self) -> Result<Connected, ExecutionError> {
        let transport = match &self.transport {
            Some(t) => t.clone(),
            None => {
                let settings = TransportConfig {
                    kind: Backend::Zenoh,
                    zenoh: self.config.zenoh.clone(),
                    lcm: LcmConfig::default(),
                };
                let t = Arc::new(BlockingTransport::open(&settings).map_err(|e| {
                    ExecutionError::Transport {
                        key: self.config.key.clone(),
                        message: e.to_string(),
                    }
                })?);
                self.transport.insert(t).clone()
            }
        };
        let remote = RemoteExecutor::connect(transport, &self.config.key, self.config.timeout)?;
        let d = remote.describe();
        let refuse = |why: String| {
            ExecutionError::InvalidConfig(format!(
                "{NAME}: the sidecar on `{}` ({} {}) {why}",
                self.config.key, d.name, d.version
            ))
        };
        if d.kind != ExecutorKind::Policy || !d.commands.contains(&CommandKind::EndEffectorDeltas) {
            return Err(refuse(format!(
                "is a {:?} executor of {:?}, not a policy of end_effector_deltas",
                d.kind, d.commands
            )));
        }
        let normalized = d.capabilities.iter().any(|c| c == NORMALIZED);
        let unnormalized = d.capabilities.iter().any(|c| c == UNNORMALIZED);
        let unnormalize = match (normalized, unnormalized) {
            (true, false) => Some(
                self.config
                    .statistics
                    .as_ref()
                    .map(|(_, _, s)| s.clone())
                    .ok_or_else(|| {
                        refuse(
                            "sends normalized actions; give `statistics` (NORA's norm_stats.json) and `unnorm_key`".into(),
                        )
                    })?,
            ),
            (false, true) => None,
            _ => {
                return Err(refuse(format!(
                    "must state exactly one of `{NORMALIZED}`, `{UNNORMALIZED}` in its capabilities, it states {:?}",
                    d.capabilities
                )));
            }
        };
        Ok(Connected {
            remote,
            unnormalize,
        })
    }
}

impl Executor for NoraExecutor {
    fn describe(&self) -> ExecutorDescription {
        let mut capabilities = vec![format!("sidecar:{}", self.config.key)];
        if let Some((path, key, _)) = &self.config.statistics {
            capabilities.push(format!("statistics:{}#{key}", path.display()));
        }
        ExecutorDescription {
            name: NAME.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            kind: ExecutorKind::Policy,
            // Read and recorded, as the `openpi` executor's `none` guidance
            // does, so that runs compare episode by episode.
            slots: vec![
                ConsumedSlot::point("pick", false),
                ConsumedSlot::point("place", false),
            ],
            commands: vec![CommandKind::EndEffectorDeltas],
            observe_every_step: true,
            capabilities,
        }
    }

    fn reset(&mut self, episode: &EpisodeSpec) -> Result<(), ExecutionError> {
        if self.sidecar.is_none() {
            self.sidecar = Some(self.connect()?);
        }
        let sidecar = self.sidecar.as_mut().expect("connected above");
        sidecar.remote.reset(episode).inspect_err(|_| {
            // Read the description again at the next episode: a restarted
            // sidecar may send the other form.
            self.sidecar = None;
        })
    }

    fn execute(&mut self, request: &ExecuteRequest) -> Result<ExecuteStep, ExecutionError> {
        let sidecar = self.sidecar.as_mut().ok_or_else(|| {
            ExecutionError::InvalidRequest(format!("{NAME}: execute before reset"))
        })?;
        let mut step = match sidecar.remote.execute(request) {
            Ok(step) => step,
            Err(e) => {
                self.sidecar = None;
                return Err(e);
            }
        };
        if let Some(stats) = &sidecar.unnormalize {
            for command in &mut step.commands {
                match command {
                    Command::EndEffectorDeltas(d) => {
                        for row in &mut d.actions {
                            *row = stats.unnormalize(row);
                        }
                    }
                    other => {
                        return Err(ExecutionError::InvalidOutcome(format!(
                            "{NAME}: a sidecar of normalized actions sent a {:?} command",
                            other.kind()
                        )));
                    }
                }
            }
        }
        Ok(step)
    }
}

impl FromConfig for NoraExecutor {
    fn from_config(config: &Json) -> Result<Self, ExecutionError> {
        Ok(NoraExecutor::new(NoraConfig::from_json(config)?))
    }
}

fn create(config: &Json) -> Result<Box<dyn Executor>, ExecutionError> {
    Ok(Box::new(NoraExecutor::from_config(config)?))
}

inventory::submit!(BuiltinExecutor { name: NAME, create });

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/norm_stats.json")
    }

    #[test]
    fn unnormalization_golden_values() {
        let s = Statistics::load(&fixture(), "bridge_orig").unwrap();
        // -1 -> q01, 1 -> q99, 0 -> the midpoint; the gripper (mask false)
        // passes through.
        let out = s.unnormalize(&[-1.0, 1.0, 0.0, 0.5, -0.5, 0.25, 0.7]);
        let want = [-0.02, 0.04, 0.01, 0.05, -0.1, 0.2, 0.7];
        for i in 0..7 {
            assert!((out[i] - want[i]).abs() < 1e-12, "{i}: {out:?} vs {want:?}");
        }
        // No mask in the file: every dimension, the gripper too.
        let s = Statistics::load(&fixture(), "other_dataset").unwrap();
        assert_eq!(
            s.unnormalize(&[-1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0])[..3],
            [0.0, 0.5, 1.0]
        );
        assert_eq!(s.unnormalize(&[0.0; 7])[6], 0.5);
    }

    #[test]
    fn bad_statistics_and_config_are_named() {
        let e = Statistics::load(&fixture(), "fractal")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no key `fractal`") && e.contains("bridge_orig"),
            "{e}"
        );
        for (config, want) in [
            (serde_json::json!({"keys": 1}), "unknown key `keys`"),
            (serde_json::json!({"key": "pvla/planner/x"}), "`key`"),
            (
                serde_json::json!({"unnorm_key": "bridge_orig"}),
                "without `statistics`",
            ),
            (
                serde_json::json!({"statistics": "/nonexistent.json"}),
                "/nonexistent.json",
            ),
            (serde_json::json!({"timeout_ms": 0}), "`timeout_ms`"),
            (serde_json::json!({"connect": []}), "`connect`"),
        ] {
            let e = NoraConfig::from_json(&config).unwrap_err().to_string();
            assert!(e.contains(want), "{config}: {e}");
        }
        let c = NoraConfig::from_json(&serde_json::json!({
            "statistics": fixture().to_str().unwrap(),
        }))
        .unwrap();
        assert_eq!(c.statistics.unwrap().1, "bridge_orig");
    }
}
