//! Helpers the training test files share.

use std::path::Path;

/// The `loss` of every step a run logged to `log.jsonl`, in order.
pub fn logged_losses(log: &Path) -> Vec<f64> {
    std::fs::read_to_string(log)
        .unwrap()
        .lines()
        .filter_map(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()?
                .get("loss")?
                .as_f64()
        })
        .collect()
}
