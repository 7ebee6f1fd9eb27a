//! A scripted test policy behind the real openpi protocol: a stand-in for
//! pi0.5, which this machine cannot run. It reads the `widowx` preset's
//! state (`observation/state` = end-effector xyz, rpy, gripper) and answers
//! Bridge-style chunks that move the tool in straight steps toward a fixed
//! point with the gripper open, so an episode's motion shows the actions
//! were applied. It is not a model and solves no task.
//!
//! A script can make given calls fail, counted over all connections:
//! `Fail` (a traceback: text frame + 1011), `Hang` (no answer), `WrongDim`
//! (a (H, 5) chunk), `Signal` (tell the test, then answer late, so the test
//! can kill the server while the client waits).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pvla_openpi::codec::{NdArray, Value};
use pvla_openpi::server::{Policy, PolicyFactory};

/// What the policy does on a given call.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scripted {
    Fail,
    Hang,
    WrongDim,
    Signal,
}

/// The policy's rows per reply (more than the preset's open-loop 4: the
/// executor must read H from the reply).
pub const CHUNK: usize = 6;
/// Metres per action row at most.
pub const STEP_M: f64 = 0.01;

pub struct ScriptedPolicy {
    goal: [f64; 3],
    calls: Arc<AtomicUsize>,
    script: Arc<BTreeMap<usize, Scripted>>,
    signal: Option<Arc<Mutex<Sender<()>>>>,
}

/// A factory of scripted policies sharing one call counter; `calls` counts
/// the observations the server received.
pub fn factory(
    goal: [f64; 3],
    script: BTreeMap<usize, Scripted>,
    signal: Option<Sender<()>>,
) -> (Arc<PolicyFactory>, Arc<AtomicUsize>) {
    let calls = Arc::new(AtomicUsize::new(0));
    let script = Arc::new(script);
    let signal = signal.map(|s| Arc::new(Mutex::new(s)));
    let counter = calls.clone();
    let make: Arc<PolicyFactory> = Arc::new(move || {
        Box::new(ScriptedPolicy {
            goal,
            calls: counter.clone(),
            script: script.clone(),
            signal: signal.clone(),
        })
    });
    (make, calls)
}

impl Policy for ScriptedPolicy {
    fn infer(&mut self, observation: &Value) -> Result<Value, String> {
        let call = self.calls.fetch_add(1, Ordering::SeqCst);
        match self.script.get(&call) {
            Some(Scripted::Fail) => {
                return Err(format!(
                    "Traceback (most recent call last):\n  File \"scripted.py\", line 1, in infer\nRuntimeError: scripted failure on call {call}"
                ));
            }
            Some(Scripted::Hang) => {
                std::thread::sleep(Duration::from_secs(5));
            }
            Some(Scripted::Signal) => {
                if let Some(s) = &self.signal {
                    let _ = s.lock().unwrap().send(());
                }
                std::thread::sleep(Duration::from_secs(2));
            }
            Some(Scripted::WrongDim) => {
                return Ok(Value::map([(
                    "actions",
                    Value::NdArray(NdArray::from_f32(vec![CHUNK, 5], &[0.0; CHUNK * 5]).unwrap()),
                )]));
            }
            None => {}
        }
        let Some(Value::NdArray(state)) = observation.get("observation/state") else {
            return Err(format!(
                "ValueError: no observation/state in {:?}",
                observation.kind()
            ));
        };
        let state = state.to_f64();
        let mut at = [state[0], state[1], state[2]];
        let mut rows = Vec::with_capacity(CHUNK * 7);
        for _ in 0..CHUNK {
            let d: Vec<f64> = (0..3).map(|i| self.goal[i] - at[i]).collect();
            let norm = d.iter().map(|v| v * v).sum::<f64>().sqrt();
            let scale = if norm > STEP_M { STEP_M / norm } else { 1.0 };
            for i in 0..3 {
                at[i] += d[i] * scale;
                rows.push((d[i] * scale) as f32);
            }
            rows.extend([0.0, 0.0, 0.0, 1.0]);
        }
        Ok(Value::map([
            (
                "actions",
                Value::NdArray(NdArray::from_f32(vec![CHUNK, 7], &rows).unwrap()),
            ),
            (
                "policy_timing",
                Value::map([("infer_ms", Value::Float(0.1))]),
            ),
        ]))
    }
}

/// A second scripted stand-in, for `guidance = "handoff"`: it does the
/// contact segments the planner hands it, and nothing else. It reads the
/// `widowx` preset's state and the prompt: a prompt holding "pick" asks it
/// to descend `depth` m below where the segment began, close the gripper,
/// wait for the fingers and lift; any other prompt to descend `depth` m and
/// open. It never moves the tool sideways, so it remembers, per
/// connection, where the current segment began (a new segment: a new
/// prompt, or the tool moved sideways since the last call: the planner had
/// it). The test gives `depth`, the approach height the
/// planner stops at: it is told the geometry a model would have to see.
pub struct ContactPolicy {
    depth: f64,
    prompts: Arc<Mutex<Vec<String>>>,
    /// The prompt, where the segment began and the fingers at the last call.
    segment: Option<(String, [f64; 3], f64)>,
    last: [f64; 3],
}

/// Rows per reply, metres per row at most, the lift after the close.
pub const CONTACT_STEP_M: f64 = 0.02;
pub const CONTACT_LIFT_M: f64 = 0.06;
/// Finger position (m) above which the gripper reads open (the WidowX
/// world's fingers run 0.015 closed to 0.037 open).
const FINGERS_OPEN_M: f64 = 0.036;

/// A factory of contact policies; `prompts` lists every prompt received.
pub fn contact_factory(depth: f64) -> (Arc<PolicyFactory>, Arc<Mutex<Vec<String>>>) {
    let prompts = Arc::new(Mutex::new(Vec::new()));
    let seen = prompts.clone();
    let make: Arc<PolicyFactory> = Arc::new(move || {
        Box::new(ContactPolicy {
            depth,
            prompts: seen.clone(),
            segment: None,
            last: [f64::NAN; 3],
        })
    });
    (make, prompts)
}

impl Policy for ContactPolicy {
    fn infer(&mut self, observation: &Value) -> Result<Value, String> {
        let (Some(Value::NdArray(state)), Some(Value::Str(prompt))) = (
            observation.get("observation/state"),
            observation.get("prompt"),
        ) else {
            return Err("ValueError: no observation/state or prompt".into());
        };
        self.prompts.lock().unwrap().push(prompt.clone());
        let state = state.to_f64();
        let at = [state[0], state[1], state[2]];
        let fingers = state[6];
        let sideways = (0..2)
            .map(|i| (at[i] - self.last[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let (start, fingers_before) = match &self.segment {
            Some((p, start, f)) if p == prompt && sideways < 0.01 => (*start, *f),
            _ => (at, fingers),
        };
        self.segment = Some((prompt.clone(), start, fingers));
        let pick = prompt.to_lowercase().contains("pick");
        let bottom = start[2] - self.depth;
        let mut z = at[2];
        let mut rows = Vec::with_capacity(CHUNK * 7);
        let mut row = |dz: f64, gripper: f64| {
            rows.extend([0.0, 0.0, dz as f32, 0.0, 0.0, 0.0, gripper as f32]);
        };
        // Still closing: the fingers moved since the last call.
        let settling = (fingers - fingers_before).abs() > 0.0005;
        for _ in 0..CHUNK {
            if z > bottom + 0.002 && (fingers > FINGERS_OPEN_M || !pick) && !(pick && settling) {
                // Descend (with the gripper as it is: open to grasp, closed to place).
                let dz = (bottom - z).max(-CONTACT_STEP_M);
                z += dz;
                row(dz, if pick { 1.0 } else { 0.0 });
            } else if !pick {
                row(0.0, 1.0);
            } else if fingers > FINGERS_OPEN_M || settling {
                row(0.0, 0.0);
            } else {
                let dz = (bottom + CONTACT_LIFT_M - z).clamp(0.0, CONTACT_STEP_M);
                z += dz;
                row(dz, 0.0);
            }
        }
        self.last = at;
        Ok(Value::map([(
            "actions",
            Value::NdArray(NdArray::from_f32(vec![CHUNK, 7], &rows).unwrap()),
        )]))
    }
}
