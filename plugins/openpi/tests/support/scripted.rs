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
