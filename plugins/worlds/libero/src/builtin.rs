//! The built-in world `libero`: a pipeline's `[world] builtin = "libero"`
//! starts the sidecar in LIBERO's venv on a free loopback port, waits for
//! its `ready` line and reaches it as a [`RemoteWorld`], so that `pvla run`
//! and `pvla check` need no sidecar started by hand and no `[transport]`.
//! Without the venv, creating the world is an error that says how to build
//! it (`plugins/worlds/libero/setup.sh`). The sidecar is killed when the
//! world is dropped.
//!
//! Config (`[world.config]`, every key optional, others refused):
//!
//! | key | meaning | default |
//! |---|---|---|
//! | `suites` | LIBERO suites to serve, e.g. `["libero_object"]` | all five |
//! | `size` | square camera image side, pixels | 256 |
//! | `ready_timeout_s` | how long the sidecar's warm-up may take | 300 |
//! | `call_timeout_ms` | how long each world call may take | 120 000 |
//! | `settle_steps` | control steps a reset lets the scene settle, arm still (openpi's protocol) | 10 |
//! | `settle_until_still_m_s` | then on until every object moves slower than this (m/s, rad/s); the extra steps are charged to the episode's budget | none |
//! | `settle_max_steps` | at most this many settle steps in all | 60 |
//!
//! `plugins/worlds/libero/oracle.py` must be given the same settle
//! (`--settle-until-still`, ...): its targets are read from the settled scene.

use std::time::Duration;

use pvla_execution::{BuiltinWorld, ExecutionError, World};
use pvla_interface::{
    ApplyReport, Command, EpisodeSpec, Evaluation, GraspPose, Observation, SceneBox,
    WorldDescription,
};
use pvla_remote::{RemoteWorld, TransportConfig};
use pvla_transport::{Backend, ZenohConfig};
use serde::de::DeserializeOwned;

use crate::{Settle, Sidecar, SidecarOptions, venv_python};

/// The name a pipeline's `[world] builtin = "..."` uses.
pub const NAME: &str = "libero";
/// The key the sidecar serves on.
const KEY: &str = "pvla/world/libero";

/// The keys of `[world.config]`.
const KEYS: [&str; 7] = [
    "suites",
    "size",
    "ready_timeout_s",
    "call_timeout_ms",
    "settle_steps",
    "settle_until_still_m_s",
    "settle_max_steps",
];

const DEFAULT_SIZE: u32 = 256;
// The sidecar's warm-up (catalogue, first env, one reset) took 40 s on 2
// cores; a machine busy with other work needs several times that.
const DEFAULT_READY_TIMEOUT_S: f64 = 300.0;
// A reset builds the task's env on first use, which can take a minute.
const DEFAULT_CALL_TIMEOUT_MS: u64 = 120_000;

#[derive(Debug)]
struct LiberoConfig {
    suites: Vec<String>,
    size: u32,
    ready_timeout_s: f64,
    call_timeout_ms: u64,
    settle: Settle,
}

impl LiberoConfig {
    /// Reads `config`; an unknown key or a value of the wrong type is an
    /// error naming the key.
    fn from_json(config: &serde_json::Value) -> Result<Self, ExecutionError> {
        let invalid =
            |message: String| ExecutionError::InvalidConfig(format!("world `{NAME}`: {message}"));
        let empty = serde_json::Map::new();
        let map = match config {
            serde_json::Value::Object(map) => map,
            serde_json::Value::Null => &empty,
            other => {
                return Err(invalid(format!("the config must be a table, not {other}")));
            }
        };
        if let Some(key) = map.keys().find(|k| !KEYS.contains(&k.as_str())) {
            return Err(invalid(format!(
                "unknown key `{key}` (the keys are {})",
                KEYS.join(", ")
            )));
        }
        let config = LiberoConfig {
            suites: field(map, "suites", Vec::new()).map_err(invalid)?,
            size: field(map, "size", DEFAULT_SIZE).map_err(invalid)?,
            ready_timeout_s: field(map, "ready_timeout_s", DEFAULT_READY_TIMEOUT_S)
                .map_err(invalid)?,
            call_timeout_ms: field(map, "call_timeout_ms", DEFAULT_CALL_TIMEOUT_MS)
                .map_err(invalid)?,
            settle: Settle {
                steps: field(map, "settle_steps", Settle::default().steps).map_err(invalid)?,
                until_still_m_s: field(map, "settle_until_still_m_s", None).map_err(invalid)?,
                max_steps: field(map, "settle_max_steps", Settle::default().max_steps)
                    .map_err(invalid)?,
            },
        };
        if let Some(speed) = config.settle.until_still_m_s
            && !(speed.is_finite() && speed > 0.0)
        {
            return Err(invalid(format!(
                "`settle_until_still_m_s` = {speed} must be a positive speed (m/s)"
            )));
        }
        if config.settle.max_steps < config.settle.steps {
            return Err(invalid(format!(
                "`settle_max_steps` = {} must be at least `settle_steps` = {}",
                config.settle.max_steps, config.settle.steps
            )));
        }
        if !(config.ready_timeout_s.is_finite() && config.ready_timeout_s > 0.0) {
            return Err(invalid(format!(
                "`ready_timeout_s` = {} must be a positive number of seconds",
                config.ready_timeout_s
            )));
        }
        if config.size == 0 {
            return Err(invalid("`size` must be at least 1 pixel".into()));
        }
        Ok(config)
    }
}

/// `map[key]` as a `T`, `default` when absent; the error names the key and
/// the value.
fn field<T: DeserializeOwned>(
    map: &serde_json::Map<String, serde_json::Value>,
    key: &str,
    default: T,
) -> Result<T, String> {
    match map.get(key) {
        None => Ok(default),
        Some(v) => serde_json::from_value(v.clone()).map_err(|e| format!("`{key}` = {v}: {e}")),
    }
}

/// LIBERO served by a sidecar this world started. Fields drop in order:
/// the Zenoh session closes before the sidecar is killed.
pub struct LiberoWorld {
    remote: RemoteWorld,
    _sidecar: Sidecar,
}

impl LiberoWorld {
    /// Starts the sidecar with `config` (the pipeline's `[world.config]`)
    /// and connects to it.
    pub fn start(config: &serde_json::Value) -> Result<Self, ExecutionError> {
        let config = LiberoConfig::from_json(config)?;
        let failed = |message: String| ExecutionError::WorldUnavailable {
            world: NAME.to_string(),
            message,
        };
        let python = venv_python().map_err(|e| failed(e.to_string()))?;
        let listen = free_loopback_endpoint().map_err(failed)?;
        let sidecar = Sidecar::start(&SidecarOptions {
            python,
            listen: listen.clone(),
            key: KEY.to_string(),
            suites: config.suites,
            size: config.size,
            ready_timeout: Duration::from_secs_f64(config.ready_timeout_s),
            settle: config.settle,
        })
        .map_err(|e| failed(e.to_string()))?;
        let settings = TransportConfig {
            kind: Backend::Zenoh,
            zenoh: ZenohConfig {
                connect: vec![listen],
                ..ZenohConfig::default()
            },
            lcm: Default::default(),
        };
        let remote = RemoteWorld::connect(
            KEY,
            &settings,
            Duration::from_millis(config.call_timeout_ms),
        )?;
        Ok(LiberoWorld {
            remote,
            _sidecar: sidecar,
        })
    }
}

/// A loopback TCP endpoint nobody listens on now, in Zenoh's notation (the
/// port is free when asked; the sidecar binds it a moment later, and a
/// failure to bind shows in its output).
fn free_loopback_endpoint() -> Result<String, String> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")
        .map_err(|e| format!("no free loopback port: {e}"))?;
    let port = listener
        .local_addr()
        .map_err(|e| format!("no free loopback port: {e}"))?
        .port();
    Ok(format!("tcp/127.0.0.1:{port}"))
}

impl World for LiberoWorld {
    fn describe(&self) -> WorldDescription {
        self.remote.describe()
    }

    fn reset(&mut self, episode: &EpisodeSpec) -> Result<Observation, ExecutionError> {
        self.remote.reset(episode)
    }

    fn observe(&mut self) -> Result<Observation, ExecutionError> {
        self.remote.observe()
    }

    fn apply(&mut self, command: &Command) -> Result<ApplyReport, ExecutionError> {
        self.remote.apply(command)
    }

    fn evaluate(&mut self) -> Result<Evaluation, ExecutionError> {
        self.remote.evaluate()
    }

    fn collision_boxes(&mut self) -> Result<Vec<SceneBox>, ExecutionError> {
        self.remote.collision_boxes()
    }

    fn grasp_hint(&mut self, pick: [f64; 3]) -> Result<GraspPose, ExecutionError> {
        self.remote.grasp_hint(pick)
    }
}

fn create(config: &serde_json::Value) -> Result<Box<dyn World>, ExecutionError> {
    Ok(Box::new(LiberoWorld::start(config)?))
}

inventory::submit!(BuiltinWorld { name: NAME, create });

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_configs_are_refused_before_anything_starts() {
        for (config, says) in [
            (
                serde_json::json!({"suite": ["libero_object"]}),
                "unknown key `suite`",
            ),
            (serde_json::json!({"size": -3}), "`size` = -3"),
            (
                serde_json::json!({"suites": "libero_object"}),
                "`suites` = \"libero_object\"",
            ),
            (
                serde_json::json!({"ready_timeout_s": 0.0}),
                "`ready_timeout_s` = 0",
            ),
            (serde_json::json!({"size": 0}), "`size` must be at least 1"),
            (
                serde_json::json!({"settle_until_still_m_s": 0.0}),
                "`settle_until_still_m_s` = 0 must be a positive speed",
            ),
            (
                serde_json::json!({"settle_steps": 20, "settle_max_steps": 12}),
                "`settle_max_steps` = 12 must be at least `settle_steps` = 20",
            ),
            (
                serde_json::json!({"settle_steps": -1}),
                "`settle_steps` = -1",
            ),
            (serde_json::json!([1, 2]), "must be a table"),
        ] {
            let message = LiberoWorld::start(&config).err().map(|e| e.to_string());
            assert!(
                message.as_deref().is_some_and(|m| m.contains(says)),
                "{config}: {message:?}"
            );
        }
    }
}
