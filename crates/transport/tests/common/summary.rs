//! What the Python peers print for a message they decoded: the same summary,
//! computed here from the message that was sent.

use pvla_interface::Heatmap;
use pvla_transport::{Message, SCHEMA_VERSION};
use serde_json::{Value, json};

fn heatmap(h: Option<&Heatmap>) -> Value {
    match h {
        None => Value::Null,
        Some(h) => json!({
            "height": h.height,
            "width": h.width,
            "sum": h.data.iter().map(|v| f64::from(*v)).sum::<f64>(),
        }),
    }
}

/// The JSON line `tests/python/*_peer.py` prints for `message`.
pub fn summary(message: &Message) -> Value {
    let h = message.header();
    let mut out = json!({
        "type": message.kind().as_str(),
        "schema": SCHEMA_VERSION,
        "header": {"stamp_ns": h.stamp_ns, "frame_id": h.frame_id, "correlation_id": h.correlation_id},
    });
    let body = match message {
        Message::SpatialTarget(t) => json!({
            "slot": t.slot, "head": t.head, "kind": t.kind.as_str(),
            "image_point": t.image_point,
            "heatmap": heatmap(t.heatmap.as_ref()),
            "trajectory": t.trajectory,
            "robot_position": t.robot_position,
        }),
        Message::Observation(m) => {
            let o = &m.observation;
            json!({
                "rgb": {"width": o.rgb.width, "height": o.rgb.height,
                        "sum": o.rgb.data.iter().map(|b| u64::from(*b)).sum::<u64>()},
                "depth": o.depth.as_ref().map(|d| json!({"width": d.width, "height": d.height,
                        "sum": d.data.iter().map(|v| f64::from(*v)).sum::<f64>()})),
                "camera": o.camera,
                "robot": o.robot,
                "instruction": o.instruction,
                "fields": o.fields,
            })
        }
        Message::ExecuteRequest(m) => json!({
            "targets": m.request.targets.iter().map(|t| json!({
                "slot": t.slot, "kind": t.kind.as_str(), "position": t.position,
                "orientation_xyzw": t.orientation_xyzw,
                "heatmap": heatmap(t.heatmap.as_ref()),
                "trajectory": t.trajectory,
            })).collect::<Vec<_>>(),
            "robot": m.request.robot,
            "obstacles": m.request.collision.obstacles.iter().map(|o| o.name.clone()).collect::<Vec<_>>(),
        }),
        Message::ExecuteResult(r) => json!({
            "done": r.step.done,
            "failure": r.step.failure.as_ref().map(|f| json!({"stage": f.stage.as_str(), "reason": f.reason})),
            "commands": r.step.commands,
            "timings": r.step.timings,
        }),
        Message::Heartbeat(b) => json!({"node": b.node, "sequence": b.sequence}),
        // The Python peers know schema 1 only (see the crate README).
        other => json!({"unsupported_by_python_peers": other.kind().as_str()}),
    };
    if let (Value::Object(out), Value::Object(body)) = (&mut out, body) {
        out.extend(body);
    }
    out
}

/// Compares two summaries, allowing float sums to differ by rounding (the
/// peer may add in another order or precision) but nothing else.
pub fn assert_same(got: &Value, want: &Value, path: &str) {
    match (got, want) {
        (Value::Number(a), Value::Number(b)) if a.is_f64() || b.is_f64() => {
            let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
            assert!(
                (a - b).abs() <= 1e-9 * b.abs().max(1.0),
                "{path}: {a} != {b}"
            );
        }
        (Value::Object(a), Value::Object(b)) => {
            let mut ka: Vec<_> = a.keys().collect();
            let mut kb: Vec<_> = b.keys().collect();
            ka.sort();
            kb.sort();
            assert_eq!(ka, kb, "{path}: keys");
            for (k, v) in b {
                assert_same(&a[k], v, &format!("{path}.{k}"));
            }
        }
        (Value::Array(a), Value::Array(b)) => {
            assert_eq!(a.len(), b.len(), "{path}: length");
            for (i, (x, y)) in a.iter().zip(b).enumerate() {
                assert_same(x, y, &format!("{path}[{i}]"));
            }
        }
        _ => assert_eq!(got, want, "{path}"),
    }
}
