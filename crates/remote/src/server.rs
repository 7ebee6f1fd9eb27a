//! Serving an executor or a world: [`serve_executor`], [`serve_world`].

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use pvla_interface::{ExecutorDescription, WorldDescription};
use pvla_transport::{
    ApplyReportMsg, ControlMsg, DescriptionMsg, ErrorMsg, EvaluationMsg, ExecuteResult,
    GraspPoseMsg, Header, Message, ObservationMsg, SceneBoxesMsg, Service, TransportError,
};

use super::{
    BlockingTransport, PROTOCOL_VERSION, call_key, check_key, check_world_key, error_kind,
};
use pvla_execution::{ExecutionError, Executor, World, validate_request};

/// A call's handler on the served thing `T`: the request in, the reply out.
type Call<T> = fn(&mut T, Message) -> Result<Message, ExecutionError>;

/// The services of one served executor or world; dropping it (or
/// [`Server::stop`]) stops serving.
struct Server {
    key: String,
    services: Vec<Service>,
}

impl Server {
    fn start<T: ?Sized + Send + 'static>(
        transport: &BlockingTransport,
        key: &str,
        served: Box<T>,
        calls: &[(&'static str, Call<T>)],
    ) -> Result<Server, ExecutionError> {
        let shared = Arc::new(Mutex::new(served));
        let mut services = Vec::new();
        for &(call, handler) in calls {
            let shared = shared.clone();
            let full_key = call_key(key, call);
            let logged_key = full_key.clone();
            let service = transport
                .serve(
                    &full_key,
                    Box::new(move |request| {
                        let started = Instant::now();
                        let _call = tracing::info_span!("serve", key = %logged_key).entered();
                        // An event on arrival too: an operator sees a call
                        // that never returns.
                        tracing::info!("request");
                        let reply = guarded(&shared, call, handler, request);
                        let ms = started.elapsed().as_secs_f64() * 1e3;
                        match &reply {
                            Message::Error(e) => tracing::warn!(
                                kind = %e.kind,
                                "refused in {ms:.1} ms: {}",
                                e.message
                            ),
                            m => tracing::info!("answered {} in {ms:.1} ms", m.kind()),
                        }
                        Ok(reply)
                    }),
                )
                .map_err(|e: TransportError| ExecutionError::Transport {
                    key: key.to_string(),
                    message: e.to_string(),
                })?;
            services.push(service);
        }
        Ok(Server {
            key: key.to_string(),
            services,
        })
    }
}

/// Runs `handler` on the served thing, turning an error into an `error`
/// reply and a panic into an `internal` one, so one bad call does not take
/// the server down.
fn guarded<T: ?Sized>(
    shared: &Mutex<Box<T>>,
    call: &str,
    handler: Call<T>,
    request: Message,
) -> Message {
    // A panic inside a call was caught and reported; the thing itself is
    // still there for the next call.
    let mut guard = shared.lock().unwrap_or_else(|e| e.into_inner());
    let (kind, message) = match catch_unwind(AssertUnwindSafe(|| handler(&mut guard, request))) {
        Ok(Ok(reply)) => return reply,
        Ok(Err(e)) => (error_kind(&e), e.to_string()),
        Err(panic) => {
            let message = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a non-string panic payload".to_string());
            (
                pvla_transport::ErrorKind::Internal,
                format!("panicked in `{call}`: {message}"),
            )
        }
    };
    Message::Error(ErrorMsg {
        header: Header::now("pvla-remote"),
        kind,
        message,
    })
}

fn wrong_request(call: &str, want: &str, got: &Message) -> ExecutionError {
    ExecutionError::InvalidRequest(format!(
        "`{call}` expects {want} message, got {}",
        got.kind()
    ))
}

/// Checks a `control` request's protocol version, naming both.
fn expect_control(call: &str, message: &Message) -> Result<(), ExecutionError> {
    match message {
        Message::Control(c) if c.protocol == PROTOCOL_VERSION => Ok(()),
        Message::Control(c) => Err(ExecutionError::InvalidRequest(format!(
            "`{call}` request speaks remote protocol version {}, this server speaks version {PROTOCOL_VERSION}",
            c.protocol
        ))),
        other => Err(wrong_request(call, "a control", other)),
    }
}

fn control_reply() -> Message {
    Message::Control(ControlMsg {
        header: Header::now("pvla-remote"),
        protocol: PROTOCOL_VERSION,
    })
}

/// Serves one executor on a key until dropped or stopped.
pub struct ExecutorServer {
    server: Server,
    description: ExecutorDescription,
}

/// Serves `executor` on `key` (`pvla/executor/<name>`) over `transport`:
/// the services `K/describe`, `K/reset` and `K/execute`. Calls are answered
/// one at a time; each call is a `tracing` span `serve` with an event on
/// arrival and one on reply.
pub fn serve_executor(
    executor: Box<dyn Executor>,
    transport: &BlockingTransport,
    key: &str,
) -> Result<ExecutorServer, ExecutionError> {
    check_key(key)?;
    let description = executor.describe();
    let calls: [(&'static str, Call<dyn Executor>); 3] = [
        ("describe", |e, m| {
            expect_control("describe", &m)?;
            Ok(Message::Description(DescriptionMsg::executor(
                Header::now("pvla-remote"),
                PROTOCOL_VERSION,
                &e.describe(),
            )))
        }),
        ("reset", |e, m| match m {
            Message::EpisodeSpec(spec) => {
                e.reset(&spec.episode)?;
                Ok(control_reply())
            }
            other => Err(wrong_request("reset", "an episode_spec", &other)),
        }),
        ("execute", |e, m| match m {
            Message::ExecuteRequest(request) => {
                validate_request(&request.request)?;
                let step = e.execute(&request.request)?;
                pvla_execution::validate_step(&step)?;
                Ok(Message::ExecuteResult(ExecuteResult {
                    header: Header::now("base_link"),
                    step,
                }))
            }
            other => Err(wrong_request("execute", "an execute_request", &other)),
        }),
    ];
    Ok(ExecutorServer {
        server: Server::start(transport, key, executor, &calls)?,
        description,
    })
}

impl ExecutorServer {
    /// Serves `executor` on `key` (the same as [`serve_executor`]).
    pub fn serve(
        transport: &BlockingTransport,
        key: &str,
        executor: Box<dyn Executor>,
    ) -> Result<Self, ExecutionError> {
        serve_executor(executor, transport, key)
    }

    /// The key this server answers on.
    pub fn key(&self) -> &str {
        &self.server.key
    }

    /// What the hosted executor said about itself when it was served.
    pub fn description(&self) -> &ExecutorDescription {
        &self.description
    }

    /// Blocks until `stop` is set (polled every 50 ms), then stops serving.
    pub fn serve_until(self, stop: &AtomicBool) {
        wait_for(stop);
    }

    /// Stops serving now (the same as dropping the server).
    pub fn stop(self) {
        drop(self.server.services);
    }
}

/// Serves one world on a key until dropped or stopped.
pub struct WorldServer {
    server: Server,
    description: WorldDescription,
}

fn observation_reply(observation: pvla_interface::Observation) -> Message {
    Message::Observation(ObservationMsg {
        header: Header::now("camera"),
        observation,
    })
}

/// Serves `world` on `key` (`pvla/world/<name>`) over `transport`: the
/// services `K/describe`, `K/reset`, `K/observe`, `K/apply`, `K/evaluate`,
/// `K/collision_boxes` and `K/grasp_hint`, answered one at a time.
pub fn serve_world(
    world: Box<dyn World>,
    transport: &BlockingTransport,
    key: &str,
) -> Result<WorldServer, ExecutionError> {
    check_world_key(key)?;
    let description = world.describe();
    let calls: [(&'static str, Call<dyn World>); 7] = [
        ("describe", |w, m| {
            expect_control("describe", &m)?;
            Ok(Message::Description(DescriptionMsg::world(
                Header::now("pvla-remote"),
                PROTOCOL_VERSION,
                &w.describe(),
            )))
        }),
        ("reset", |w, m| match m {
            Message::EpisodeSpec(spec) => Ok(observation_reply(w.reset(&spec.episode)?)),
            other => Err(wrong_request("reset", "an episode_spec", &other)),
        }),
        ("observe", |w, m| {
            expect_control("observe", &m)?;
            Ok(observation_reply(w.observe()?))
        }),
        ("apply", |w, m| match m {
            Message::Command(c) => {
                c.command
                    .validate()
                    .map_err(|e| ExecutionError::InvalidRequest(e.to_string()))?;
                Ok(Message::ApplyReport(ApplyReportMsg {
                    header: Header::now("base_link"),
                    report: w.apply(&c.command)?,
                }))
            }
            other => Err(wrong_request("apply", "a command", &other)),
        }),
        ("evaluate", |w, m| {
            expect_control("evaluate", &m)?;
            Ok(Message::Evaluation(EvaluationMsg {
                header: Header::now("pvla-remote"),
                evaluation: w.evaluate()?,
            }))
        }),
        ("collision_boxes", |w, m| {
            expect_control("collision_boxes", &m)?;
            Ok(Message::SceneBoxes(SceneBoxesMsg {
                header: Header::now("base_link"),
                boxes: w.collision_boxes()?,
            }))
        }),
        ("grasp_hint", |w, m| match m {
            Message::GraspHintRequest(r) => Ok(Message::GraspPose(GraspPoseMsg {
                header: Header::now("base_link"),
                grasp: w.grasp_hint(r.pick)?,
            })),
            other => Err(wrong_request("grasp_hint", "a grasp_hint_request", &other)),
        }),
    ];
    Ok(WorldServer {
        server: Server::start(transport, key, world, &calls)?,
        description,
    })
}

impl WorldServer {
    /// The key this server answers on.
    pub fn key(&self) -> &str {
        &self.server.key
    }

    /// What the hosted world said about itself when it was served.
    pub fn description(&self) -> &WorldDescription {
        &self.description
    }

    /// Blocks until `stop` is set (polled every 50 ms), then stops serving.
    pub fn serve_until(self, stop: &AtomicBool) {
        wait_for(stop);
    }

    /// Stops serving now (the same as dropping the server).
    pub fn stop(self) {
        drop(self.server.services);
    }
}

fn wait_for(stop: &AtomicBool) {
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(50));
    }
}
