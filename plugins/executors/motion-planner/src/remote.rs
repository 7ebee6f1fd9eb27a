//! [`RemotePlanner`]: the planner protocol over Zenoh, and the
//! `curobo-planner` executor that uses it.
//!
//! Each call is a Zenoh query on `K/<call>` (`K = pvla/planner/<name>`,
//! calls `describe`, `set_world`, `plan_pose`, `plan_joint`) whose payload
//! is a msgpack map `{"protocol": 1, "body": {...}}`; the reply is
//! `{"protocol": 1, "type": "description" | "world_set" | "plan" | "error",
//! "body": {...}}`. Bodies are the serde forms of [`crate::planner`]'s
//! types; `plugins/executors/curobo-bridge/README.md` spells them out. The session is
//! a Zenoh peer with explicit endpoints and multicast scouting off
//! (`pvla_transport::zenoh::zenoh_config`), like every pipeline's.
//!
//! The client keeps no session with the planner beyond the Zenoh link: a
//! restarted sidecar answers the next call (the executor sends the world
//! before every plan).

use std::time::{Duration, Instant};

use pvla_execution::{BuiltinExecutor, ExecutionError, Executor};
use pvla_motion::RobotModel;
use pvla_transport::ZenohConfig;
use serde::de::{DeserializeOwned, IgnoredAny};
use serde::{Deserialize, Serialize};
use zenoh::Wait;

use crate::planner::{
    PLANNER_PROTOCOL_VERSION, PlanJointRequest, PlanPoseRequest, PlanResult, Planner,
    PlannerDescription, SetWorldRequest, check_result,
};
use crate::{MotionPlanner, PlannerConfig, PlannerError};

/// Executor name of the planner executor on the cuRobo sidecar.
pub const CUROBO_NAME: &str = "curobo-planner";

/// Where planners are served: `pvla/planner/<name>`.
pub const PLANNER_PREFIX: &str = "pvla/planner/";

/// The key the cuRobo sidecar serves on by default.
pub const DEFAULT_KEY: &str = "pvla/planner/curobo";

/// The endpoint the cuRobo sidecar listens on by default.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7460";

/// A planner in another process, reached over Zenoh.
pub struct RemotePlanner {
    session: zenoh::Session,
    key: String,
    timeout: Duration,
    connect_timeout: Duration,
    /// Read on first use.
    description: Option<PlannerDescription>,
}

impl std::fmt::Debug for RemotePlanner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemotePlanner")
            .field("key", &self.key)
            .field("timeout", &self.timeout)
            .field("planner", &self.description.as_ref().map(|d| &d.planner))
            .finish()
    }
}

#[derive(Serialize)]
struct RequestOut<'a, B> {
    protocol: u32,
    body: &'a B,
}

/// An empty body (`describe`).
#[derive(Serialize)]
struct Empty {}

/// The first pass over a reply: what decides how to read the rest.
#[derive(Deserialize)]
struct ReplyHead {
    protocol: u32,
    #[serde(rename = "type")]
    kind: String,
    #[serde(rename = "body")]
    _body: IgnoredAny,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ReplyIn<B> {
    #[serde(rename = "protocol")]
    _protocol: u32,
    #[serde(rename = "type")]
    _kind: String,
    body: B,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldSet {
    cuboids: usize,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ErrorBody {
    kind: String,
    message: String,
}

impl RemotePlanner {
    /// Opens a Zenoh peer session as `settings` say, for the planner on
    /// `key`. Nothing is asked of the planner yet: its description is read
    /// on first use, retrying until `connect_timeout` has passed (a sidecar
    /// still warming up, or a link still being set up, answers nothing yet);
    /// each later call waits at most `timeout`.
    pub fn open(
        settings: &ZenohConfig,
        key: &str,
        timeout: Duration,
        connect_timeout: Duration,
    ) -> Result<RemotePlanner, PlannerError> {
        check_key(key)?;
        let transport = |message: String| PlannerError::Transport {
            key: key.to_string(),
            message,
        };
        let config =
            pvla_transport::zenoh::zenoh_config(settings).map_err(|e| transport(e.to_string()))?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| transport(format!("cannot open the zenoh session: {e}")))?;
        Ok(RemotePlanner {
            session,
            key: key.to_string(),
            timeout,
            connect_timeout,
            description: None,
        })
    }

    /// [`RemotePlanner::open`], then the description, now.
    pub fn connect(
        settings: &ZenohConfig,
        key: &str,
        timeout: Duration,
        connect_timeout: Duration,
    ) -> Result<RemotePlanner, PlannerError> {
        let mut planner = RemotePlanner::open(settings, key, timeout, connect_timeout)?;
        planner.describe()?;
        Ok(planner)
    }

    /// The key the planner is served on.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Asks the planner for its description now.
    pub fn fetch_description(&self) -> Result<PlannerDescription, PlannerError> {
        self.call("describe", &Empty {}, "description")
    }

    /// One query on `K/call` and its reply's body of type `want`.
    fn call<B: Serialize, R: DeserializeOwned>(
        &self,
        call: &str,
        body: &B,
        want: &str,
    ) -> Result<R, PlannerError> {
        let key = format!("{}/{call}", self.key);
        let planner_name = self.planner_name();
        let bad = |message: String| PlannerError::InvalidReply {
            planner: planner_name.clone(),
            message: format!("`{key}`: {message}"),
        };
        let bytes = rmp_serde::to_vec_named(&RequestOut {
            protocol: PLANNER_PROTOCOL_VERSION,
            body,
        })
        .map_err(|e| PlannerError::Transport {
            key: key.clone(),
            message: format!("cannot encode the request: {e}"),
        })?;
        let started = Instant::now();
        let unreachable = |started: Instant| {
            let waited = started.elapsed();
            let message = if waited + Duration::from_millis(10) >= self.timeout {
                "the planner did not answer in time: it is up but hung or too slow".to_string()
            } else {
                format!(
                    "no planner answered (gave up after {waited:.0?}): nobody serves the key, or its process went away"
                )
            };
            PlannerError::Unreachable {
                key: key.clone(),
                timeout: self.timeout,
                message,
            }
        };
        let replies = self
            .session
            .get(key.clone())
            .payload(bytes)
            .timeout(self.timeout)
            .wait()
            .map_err(|e| PlannerError::Transport {
                key: key.clone(),
                message: format!("zenoh get: {e}"),
            })?;
        // The channel closes without a reply when the query times out or
        // every peer that could answer has gone.
        let reply = replies.recv().map_err(|_| unreachable(started))?;
        let sample = match reply.result() {
            Ok(sample) => sample,
            Err(err) => {
                let message = String::from_utf8_lossy(&err.payload().to_bytes()).into_owned();
                // Zenoh's own answer to a query that ran out of time.
                if message == "Timeout" {
                    return Err(unreachable(started));
                }
                return Err(PlannerError::Remote {
                    key: key.clone(),
                    message,
                });
            }
        };
        let payload = sample.payload().to_bytes();
        let head: ReplyHead = rmp_serde::from_slice(&payload)
            .map_err(|e| bad(format!("the reply is not a planner envelope: {e}")))?;
        if head.protocol != PLANNER_PROTOCOL_VERSION {
            return Err(bad(format!(
                "the planner speaks planner protocol version {}, this client speaks version {PLANNER_PROTOCOL_VERSION}",
                head.protocol
            )));
        }
        if head.kind == "error" {
            let e: ReplyIn<ErrorBody> = rmp_serde::from_slice(&payload)
                .map_err(|e| bad(format!("malformed error reply: {e}")))?;
            return Err(match e.body.kind.as_str() {
                "invalid_request" => PlannerError::InvalidRequest {
                    planner: planner_name.clone(),
                    message: e.body.message,
                },
                _ => PlannerError::Remote {
                    key: key.clone(),
                    message: format!("{}: {}", e.body.kind, e.body.message),
                },
            });
        }
        if head.kind != want {
            return Err(bad(format!(
                "answered with a `{}` reply instead of `{want}`",
                head.kind
            )));
        }
        let reply: ReplyIn<R> = rmp_serde::from_slice(&payload)
            .map_err(|e| bad(format!("malformed `{want}` reply: {e}")))?;
        Ok(reply.body)
    }

    /// The planner's name once described, else its key.
    fn planner_name(&self) -> String {
        self.description
            .as_ref()
            .map_or_else(|| self.key.clone(), |d| d.planner.clone())
    }

    fn plan(&mut self, call: &str, body: &impl Serialize) -> Result<PlanResult, PlannerError> {
        let description = self.describe()?;
        let result: PlanResult = self.call(call, body, "plan")?;
        check_result(&result, &description.joint_names, &description.planner)?;
        Ok(result)
    }
}

impl Planner for RemotePlanner {
    fn describe(&mut self) -> Result<PlannerDescription, PlannerError> {
        if let Some(d) = &self.description {
            return Ok(d.clone());
        }
        let deadline = Instant::now() + self.connect_timeout;
        let description = loop {
            match self.fetch_description() {
                Ok(d) => break d,
                Err(PlannerError::Unreachable { .. }) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(e) => return Err(e),
            }
        };
        self.description = Some(description.clone());
        Ok(description)
    }

    fn set_world(&mut self, request: &SetWorldRequest) -> Result<(), PlannerError> {
        let set: WorldSet = self.call("set_world", request, "world_set")?;
        if set.cuboids != request.cuboids.len() {
            return Err(PlannerError::InvalidReply {
                planner: self.planner_name(),
                message: format!(
                    "set_world took {} cuboids of the {} sent",
                    set.cuboids,
                    request.cuboids.len()
                ),
            });
        }
        Ok(())
    }

    fn plan_pose(&mut self, request: &PlanPoseRequest) -> Result<PlanResult, PlannerError> {
        self.plan("plan_pose", request)
    }

    fn plan_joint(&mut self, request: &PlanJointRequest) -> Result<PlanResult, PlannerError> {
        self.plan("plan_joint", request)
    }
}

/// Checks that `key` is `pvla/planner/<name>` with a plain name.
pub fn check_key(key: &str) -> Result<(), PlannerError> {
    let name = key.strip_prefix(PLANNER_PREFIX).unwrap_or("");
    if name.is_empty() || name.contains(['*', '$', '?', '#', '/']) {
        return Err(PlannerError::InvalidConfig(format!(
            "a planner key must be `{PLANNER_PREFIX}<name>` with a plain name, got `{key}`"
        )));
    }
    Ok(())
}

/// The `curobo-planner` config keys beyond [`PlannerConfig::KEYS`].
const REMOTE_KEYS: [&str; 5] = [
    "key",
    "connect",
    "listen",
    "timeout_ms",
    "connect_timeout_ms",
];

/// Where the `curobo-planner` executor finds its planner: the
/// `[executor.config]` keys `key` (default [`DEFAULT_KEY`]), `connect`
/// (default `[DEFAULT_ENDPOINT]`), `listen` (default none), `timeout_ms`
/// (each call, default 30 000: cuRobo on a CPU takes seconds) and
/// `connect_timeout_ms` (the first `describe`, default 20 000).
#[derive(Debug, Clone, PartialEq)]
pub struct RemotePlannerConfig {
    pub key: String,
    pub zenoh: ZenohConfig,
    pub timeout: Duration,
    pub connect_timeout: Duration,
}

impl RemotePlannerConfig {
    pub fn from_json(config: &serde_json::Value) -> Result<RemotePlannerConfig, ExecutionError> {
        let invalid =
            |m: String| ExecutionError::InvalidConfig(format!("{CUROBO_NAME} config {m}"));
        let get = |k: &str| config.as_object().and_then(|t| t.get(k));
        let key = match get("key") {
            None => DEFAULT_KEY.to_string(),
            Some(v) => v
                .as_str()
                .ok_or_else(|| invalid(format!("`key` must be a string, got {v}")))?
                .to_string(),
        };
        check_key(&key).map_err(|e| invalid(format!("`key`: {e}")))?;
        let endpoints = |k: &str, default: Vec<String>| -> Result<Vec<String>, ExecutionError> {
            match get(k) {
                None => Ok(default),
                Some(serde_json::Value::Array(items)) => items
                    .iter()
                    .map(|i| {
                        i.as_str().map(str::to_string).ok_or_else(|| {
                            invalid(format!("`{k}` must be a list of endpoint strings, got {i}"))
                        })
                    })
                    .collect(),
                Some(v) => Err(invalid(format!(
                    "`{k}` must be a list of endpoint strings, got {v}"
                ))),
            }
        };
        let millis = |k: &str, default: u64| -> Result<Duration, ExecutionError> {
            match get(k) {
                None => Ok(Duration::from_millis(default)),
                Some(v) => v
                    .as_u64()
                    .filter(|ms| *ms > 0)
                    .map(Duration::from_millis)
                    .ok_or_else(|| {
                        invalid(format!("`{k}` must be a positive integer (ms), got {v}"))
                    }),
            }
        };
        Ok(RemotePlannerConfig {
            key,
            zenoh: ZenohConfig {
                listen: endpoints("listen", Vec::new())?,
                connect: endpoints("connect", vec![DEFAULT_ENDPOINT.to_string()])?,
                config_file: None,
                multicast_scouting: false,
            },
            timeout: millis("timeout_ms", 30_000)?,
            connect_timeout: millis("connect_timeout_ms", 20_000)?,
        })
    }
}

/// The `curobo-planner` executor: the planner executor on the planner
/// served where `config` says. The sidecar is first asked at the first
/// episode (so `pvla check` needs none running); until it answers, each
/// episode is a planning failure naming the key.
pub fn curobo_planner(config: &serde_json::Value) -> Result<MotionPlanner, ExecutionError> {
    let planner_config = PlannerConfig::from_json_for(CUROBO_NAME, config, &REMOTE_KEYS)?;
    let remote = RemotePlannerConfig::from_json(config)?;
    let planner = RemotePlanner::open(
        &remote.zenoh,
        &remote.key,
        remote.timeout,
        remote.connect_timeout,
    )
    .map_err(|e| ExecutionError::InvalidConfig(format!("{CUROBO_NAME}: {e}")))?;
    MotionPlanner::with_planner(
        CUROBO_NAME,
        planner_config,
        RobotModel::wx250s(),
        Box::new(planner),
    )
}

fn create(config: &serde_json::Value) -> Result<Box<dyn Executor>, ExecutionError> {
    Ok(Box::new(curobo_planner(config)?))
}

inventory::submit!(BuiltinExecutor {
    name: CUROBO_NAME,
    create
});
