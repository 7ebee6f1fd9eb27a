//! Per-call overhead of an executor plugin: the same `execute` called
//! directly through the `Executor` trait, through the C ABI into the Rust
//! SDK build of that type, and through the C ABI into the C plugin that
//! implements the same reachability check.
//!
//! Run: `cargo bench --bench executors`. The request is the conformance
//! suite's pick/place request (an 8x8 OFG heatmap on `pick`, an oriented
//! point on `place`), inside the workspace sphere, so every call succeeds.

#[path = "../crates/executors/tests/support/mod.rs"]
mod support;

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use pointing_vla::executors::conformance::valid_request;
use pointing_vla::executors::{Executor, FromConfig, PluginExecutor};
use pvla_example_reachability::ReachabilityExecutor;

fn execute_overhead(c: &mut Criterion) {
    let config = serde_json::json!({"center": [0.3, 0.0, 0.1], "radius": 0.5});
    let mut direct = ReachabilityExecutor::from_config(&config).unwrap();
    let rust_plugin = support::build_rust_plugin("pvla-example-reachability");
    let mut through_abi = PluginExecutor::open(&rust_plugin, None, &config).unwrap();
    let c_plugin = support::compile_c_plugin("examples/c-plugin/reachability.c");
    let mut c_through_abi = PluginExecutor::open(&c_plugin, None, &config).unwrap();
    let request = valid_request(&direct.describe().slots).unwrap();
    for executor in [
        &mut direct as &mut dyn Executor,
        &mut through_abi,
        &mut c_through_abi,
    ] {
        assert!(executor.execute(&request).unwrap().success);
    }

    let mut group = c.benchmark_group("executor_execute");
    group.measurement_time(Duration::from_secs(4));
    group.bench_function("direct_trait_call", |b| {
        b.iter(|| direct.execute(black_box(&request)).unwrap())
    });
    group.bench_function("c_abi_rust_sdk_plugin", |b| {
        b.iter(|| through_abi.execute(black_box(&request)).unwrap())
    });
    group.bench_function("c_abi_c_plugin", |b| {
        b.iter(|| c_through_abi.execute(black_box(&request)).unwrap())
    });
    group.finish();
}

criterion_group!(benches, execute_overhead);
criterion_main!(benches);
