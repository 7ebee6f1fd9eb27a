//! `include/pvla_executor.h`, `include/pvla_world.h` and `src/abi.rs` describe the same ABIs: a C
//! program compiled against the header prints every size, alignment, field
//! offset and constant, and each must equal its Rust counterpart. A field
//! added, removed, reordered or retyped on one side only fails here.
#![allow(clippy::unwrap_used)]

use pvla_test_support as support;

use std::collections::BTreeMap;
use std::mem::{align_of, offset_of, size_of};
use std::process::Command;

use pvla_execution::abi::*;

fn rust_layout() -> BTreeMap<String, i64> {
    let mut m = BTreeMap::new();
    let mut put = |k: &str, v: usize| {
        m.insert(k.to_string(), v as i64);
    };
    macro_rules! layout {
        ($t:ident { $($f:ident),* }) => {
            put(concat!("sizeof(", stringify!($t), ")"), size_of::<$t>());
            put(concat!("alignof(", stringify!($t), ")"), align_of::<$t>());
            $(put(concat!("offsetof(", stringify!($t), ", ", stringify!($f), ")"), offset_of!($t, $f));)*
        };
    }
    layout!(PvlaSlotTarget {
        slot,
        head,
        kind,
        has_orientation,
        position,
        orientation_xyzw,
        image_point,
        heatmap,
        heatmap_height,
        heatmap_width,
        trajectory,
        trajectory_len,
        has_grasp,
        grasp
    });
    layout!(PvlaGraspPose {
        position,
        closing_axis,
        yaw,
        object_width_m,
        opening_m,
        support_z,
        surface_z,
        source,
        has_object_centre,
        object_centre
    });
    layout!(PvlaObservationView {
        rgb,
        width,
        height,
        depth,
        depth_width,
        depth_height,
        meta_json
    });
    layout!(PvlaObservationOut {
        rgb,
        width,
        height,
        depth,
        depth_width,
        depth_height,
        meta_json
    });
    layout!(PvlaExecuteRequest {
        step,
        targets,
        target_count,
        robot_json,
        collision_json,
        observation
    });
    layout!(PvlaWorldVtable {
        create,
        describe,
        reset,
        observe,
        apply,
        evaluate,
        collision_boxes,
        grasp_hint,
        destroy,
        free_string
    });
    layout!(PvlaExecutorVtable {
        create,
        describe,
        reset,
        execute,
        destroy,
        free_string
    });
    for (name, value) in [
        (
            "PVLA_EXECUTOR_ABI_VERSION",
            i64::from(PVLA_EXECUTOR_ABI_VERSION),
        ),
        ("PVLA_WORLD_ABI_VERSION", i64::from(PVLA_WORLD_ABI_VERSION)),
        ("PVLA_GRASP_PERCEPTION", i64::from(PVLA_GRASP_PERCEPTION)),
        ("PVLA_GRASP_SIMULATOR", i64::from(PVLA_GRASP_SIMULATOR)),
        ("PVLA_STATUS_OK", i64::from(PVLA_STATUS_OK)),
        (
            "PVLA_STATUS_INVALID_CONFIG",
            i64::from(PVLA_STATUS_INVALID_CONFIG),
        ),
        (
            "PVLA_STATUS_INVALID_REQUEST",
            i64::from(PVLA_STATUS_INVALID_REQUEST),
        ),
        ("PVLA_STATUS_INTERNAL", i64::from(PVLA_STATUS_INTERNAL)),
        ("PVLA_KIND_POINT", i64::from(PVLA_KIND_POINT)),
        ("PVLA_KIND_HEATMAP", i64::from(PVLA_KIND_HEATMAP)),
        ("PVLA_KIND_TRAJECTORY", i64::from(PVLA_KIND_TRAJECTORY)),
    ] {
        m.insert(name.to_string(), value);
    }
    m
}

#[test]
fn header_and_rust_definitions_agree() {
    let program = support::compile_c_program(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/header/layout.c"),
    );
    let output = Command::new(&program)
        .output()
        .expect("run the layout program");
    assert!(output.status.success());
    let c: BTreeMap<String, i64> = String::from_utf8(output.stdout)
        .unwrap()
        .lines()
        .map(|line| {
            let (name, value) = line.rsplit_once(' ').expect("name value");
            (name.to_string(), value.parse().expect("a number"))
        })
        .collect();
    let rust = rust_layout();
    let mismatches: Vec<String> = rust
        .keys()
        .chain(c.keys())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .filter(|k| rust.get(*k) != c.get(*k))
        .map(|k| format!("{k}: header {:?}, Rust {:?}", c.get(k), rust.get(k)))
        .collect();
    assert!(
        mismatches.is_empty(),
        "header and abi.rs drifted:\n{}",
        mismatches.join("\n")
    );
}
