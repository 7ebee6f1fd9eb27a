//! Per-call overhead of an executor plugin: the same `execute` called
//! directly through the `Executor` trait, through the C ABI into the Rust
//! SDK build of that type, through the C ABI into the C plugin that
//! implements the same reachability check, and as a round trip to a remote
//! executor (the Rust type served by `ExecutorServer`) over Zenoh on
//! loopback: two sessions in this process, TCP 127.0.0.1, multicast
//! scouting off, msgpack both ways.
//!
//! Run: `cargo bench --bench executors`. The request is the conformance
//! suite's pick/place request (an 8x8 OFG heatmap on `pick`, an oriented
//! point on `place`), inside the workspace sphere, so every call succeeds.
#![allow(clippy::unwrap_used)]

mod common;
use pvla_test_support as support;

use std::hint::black_box;
use std::time::Duration;

use common::ServedReachability;
use criterion::{Criterion, criterion_group, criterion_main};
use pointing_vla::conformance::valid_request;
use pointing_vla::execution::{Executor, FromConfig};
use pointing_vla::plugin_host::PluginExecutor;
use pvla_example_reachability::ReachabilityExecutor;

fn execute_overhead(c: &mut Criterion) {
    let config = serde_json::json!({"center": [0.3, 0.0, 0.1], "radius": 0.5});
    let mut direct = ReachabilityExecutor::from_config(&config).unwrap();
    let rust_plugin = support::build_rust_plugin("pvla-example-reachability");
    let mut through_abi = PluginExecutor::open(&rust_plugin, None, &config).unwrap();
    let c_plugin = support::compile_c_plugin("examples/c-plugin/reachability.c");
    let mut c_through_abi = PluginExecutor::open(&c_plugin, None, &config).unwrap();
    let request = valid_request(&direct.describe().slots).unwrap();

    let key = format!("pvla/executor/bench{}", std::process::id());
    let mut served = ServedReachability::start(&config, &key);
    let remote = &mut served.remote;

    for executor in [
        &mut direct as &mut dyn Executor,
        &mut through_abi,
        &mut c_through_abi,
        &mut *remote,
    ] {
        let step = executor.execute(&request).unwrap();
        assert!(step.done && step.failure.is_none(), "{step:?}");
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
    group.bench_function("remote_zenoh_loopback", |b| {
        b.iter(|| remote.execute(black_box(&request)).unwrap())
    });
    group.finish();
}

criterion_group!(benches, execute_overhead);
criterion_main!(benches);
