//! The reader's rules, section by section, on one valid pipeline and the
//! files that extend it.

use super::*;
use crate::kinds::{Readout, TargetGeometry};
use pvla_geometry::DepthLookup;
use pvla_interface::{CollisionSource, MAX_JSON_SAFE_SEED};

/// A valid pipeline; each case below is a child file that extends it.
const BASE: &str = include_str!("../../tests/fixtures/valid_pipeline.toml");

/// Load `BASE` with `extra` appended through a child file, so `extra`
/// overrides keys of a valid pipeline.
fn load_with(extra: &str) -> std::result::Result<Pipeline, ContractsError> {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("base.toml"), BASE).unwrap();
    let child = dir.path().join("child.toml");
    std::fs::write(&child, format!("extends = \"base.toml\"\n{extra}")).unwrap();
    Pipeline::load(&child)
}

#[test]
fn grasp_overrides_the_gripper_numbers_and_refuses_bad_ones() {
    let p = load_with("").unwrap();
    assert_eq!(p.grasp, GraspOptions::default());
    let p = load_with("[grasp]\nmax_opening_m = 0.08\ncompact_extent_m = 0.075\n").unwrap();
    assert_eq!(p.grasp.max_opening_m, 0.08);
    assert_eq!(p.grasp.compact_extent_m, 0.075);
    assert_eq!(
        p.grasp.opening_margin_m,
        GraspOptions::default().opening_margin_m
    );
    let (message, at) = error_of("[grasp]\nmax_openin_m = 0.08\n");
    assert!(
        message.contains("unknown key `max_openin_m` in [grasp]"),
        "{message}"
    );
    assert_eq!(at.0, 2);
    let (message, at) = error_of("[grasp]\nmax_opening_m = 0.08\ngrasp_height_fraction = 1.5\n");
    assert!(message.contains("grasp_height_fraction"), "{message}");
    assert!(message.contains("(0, 1]"), "{message}");
    assert_eq!(at.0, 3);
    let p = load_with(
        "[grasp]\nrelease_over = \"object_centre\"\npad_reach_m = 0.01\nsupport_radius_m = 0.18\n",
    )
    .unwrap();
    assert_eq!(p.release_over, ReleaseOver::ObjectCentre);
    assert_eq!(p.grasp.pad_reach_m, 0.01);
    assert_eq!(p.grasp.support_radius_m, 0.18);
    assert_eq!(load_with("").unwrap().release_over, ReleaseOver::Pinch);
    let (message, _) = error_of("[grasp]\nrelease_over = \"centroid\"\n");
    assert!(
        message.contains("unknown release_over `centroid`"),
        "{message}"
    );
    let (message, _) = error_of("[grasp]\nmax_opening_m = \"wide\"\n");
    assert!(message.contains("max_opening_m"), "{message}");
}

/// The error of `extra`, with its (line, column) in the child file.
fn error_of(extra: &str) -> (String, (usize, usize)) {
    let err = load_with(extra).expect_err("the pipeline should be rejected");
    let at = err.location().expect("a pipeline error has a location");
    assert!(
        at.path().ends_with("child.toml"),
        "error in {}: {err}",
        at.path().display()
    );
    // Lines of the child file, minus its `extends` line.
    let (line, column) = at.line_column();
    (err.to_string(), (line - 1, column))
}

/// The error of `BASE` with `from` replaced by `to`, in one file.
fn error_in_one_file(from: &str, to: &str) -> String {
    assert!(BASE.contains(from));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.toml");
    std::fs::write(&path, BASE.replace(from, to)).unwrap();
    Pipeline::load(&path).unwrap_err().to_string()
}

#[test]
fn the_world_defaults_to_the_embedded_sim_and_collision_to_depth() {
    let p = load_with("").unwrap();
    assert!(
        matches!(&p.world.source, ComponentSource::Builtin { name } if name.value == DEFAULT_WORLD)
    );
    assert_eq!(p.executor.collision, CollisionSource::Depth);
    assert_eq!(p.executor.max_calls, DEFAULT_MAX_CALLS);
    let p = load_with(
        "[world]\nplugin = \"libworld.so\"\nconfig = { grasp_hint = \"simulator\" }\n[executor]\nbuiltin = \"motion-planner\"\ncollision = \"simulator\"\nmax_calls = 50\n",
    )
    .unwrap();
    assert!(matches!(&p.world.source, ComponentSource::Plugin { .. }));
    assert_eq!(
        p.world.config,
        serde_json::json!({"grasp_hint": "simulator"})
    );
    assert_eq!(p.executor.collision, CollisionSource::Simulator);
    assert_eq!(p.executor.max_calls, 50);
}

#[test]
fn bad_world_and_collision_settings_are_located() {
    let (message, at) =
        error_of("[executor]\nbuiltin = \"motion-planner\"\ncollision = \"lidar\"\n");
    assert!(
        message.contains("`collision` in [executor]") && message.contains("lidar"),
        "{message}"
    );
    assert_eq!(at.0, 3);
    let (message, _) =
        error_of("[world]\nremote = \"pvla/executor/sim\"\n[transport]\nkind = \"zenoh\"\n");
    assert!(message.contains("`pvla/world/<name>`"), "{message}");
    let (message, _) = error_of("[world]\nremote = \"pvla/world/sim\"\n");
    assert!(
        message.contains("remote world") && message.contains("local"),
        "{message}"
    );
    let (message, _) = error_of("[world]\nconfig = { a = 1 }\n");
    assert!(message.contains("[world] names no world"), "{message}");
}

#[test]
fn a_valid_pipeline_resolves() {
    let p = load_with("").unwrap();
    let names: Vec<&str> = p.contract.slots.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["pick", "place"], "slots run in `order`");
    let pick = &p.contract.slots[0];
    assert_eq!(pick.readout, Readout::HeatmapPeak);
    assert_eq!(
        pick.emits,
        TargetGeometry::Heatmap {
            height: 32,
            width: 48
        }
    );
    assert!(pick.default_template);
    assert_eq!(pick.template.variables(), ["instruction", "source"]);
    assert_eq!(p.contract.slots[1].readout, Readout::Direct);
    assert_eq!(p.camera.camera.width(), 640);
    assert_eq!(p.camera.depth.lookup, DepthLookup::WindowMedian { size: 5 });
    assert_eq!(p.transport, TransportSection::Local);
    assert_eq!(p.executor.config, serde_json::json!({}));
    assert_eq!(p.backbone.kind(), "embedded");
    assert!(p.backbone.checkpoint.value.ends_with("w/model"));
    assert!(p.backbone.checkpoint.at.path().ends_with("base.toml"));
    assert_eq!(p.run.seed, Some(3));
    assert_eq!(p.run.tasks[0].value, "spoon_on_towel");
}

#[test]
fn a_slot_lift_defaults_to_the_point_and_is_checked() {
    let p = load_with("").unwrap();
    assert!(p.contract.slots.iter().all(|s| s.lift == SlotLift::Point));
    let p = load_with("[contract.slots.place]\nlift = \"compact_top\"\n").unwrap();
    assert_eq!(p.contract.slots[1].lift, SlotLift::CompactTop);
    assert_eq!(p.contract.slots[0].lift, SlotLift::Point);
    let (message, at) = error_of("[contract.slots.place]\nlift = \"centroid\"\n");
    assert!(
        message.contains("unknown lift `centroid`") && message.contains("[contract.slots.place]"),
        "{message}"
    );
    assert_eq!(at.0, 2);
}

#[test]
fn a_footprint_lift_reads_its_radius_and_refuses_a_bad_one() {
    let p = load_with("[contract.slots.place]\nlift = \"footprint_centre\"\n").unwrap();
    assert_eq!(
        p.contract.slots[1].lift,
        SlotLift::FootprintCentre { radius_m: None }
    );
    let p = load_with("[contract.slots.place]\nlift = \"footprint_centre\"\nlift_radius_m = 0.2\n")
        .unwrap();
    assert_eq!(
        p.contract.slots[1].lift,
        SlotLift::FootprintCentre {
            radius_m: Some(0.2)
        }
    );
    let (message, at) =
        error_of("[contract.slots.place]\nlift = \"footprint_centre\"\nlift_radius_m = -0.2\n");
    assert!(message.contains("not a positive length"), "{message}");
    assert_eq!(at.0, 3);
    let (message, at) = error_of("[contract.slots.place]\nlift_radius_m = 0.2\n");
    assert!(
        message.contains("read only with lift = \"footprint_centre\", not `point`"),
        "{message}"
    );
    assert_eq!(at.0, 2);
}

#[test]
fn the_executor_config_passes_through_as_json() {
    let p = load_with(
        "[executor.config]\nspeed = 0.5\nmode = \"fast\"\nlimits = [1, 2]\n[executor.config.nested]\nok = true\n",
    )
    .unwrap();
    assert_eq!(
        p.executor.config,
        serde_json::json!({"speed": 0.5, "mode": "fast", "limits": [1, 2], "nested": {"ok": true}})
    );
    let (message, _) = error_of("[executor.config]\nx = nan\n");
    assert!(message.contains("JSON has no NaN"), "{message}");
}

#[test]
fn unknown_keys_are_errors_at_the_key() {
    let (message, at) = error_of("[camera.depth]\npolcy = \"exact\"\n");
    assert!(
        message.contains("unknown key `polcy` in [camera.depth]"),
        "{message}"
    );
    assert_eq!(at, (2, 1));
    let err = load_with("[camera.depth]\npolcy = \"exact\"\n").unwrap_err();
    let help = miette::Diagnostic::help(&err).unwrap().to_string();
    assert!(help.contains("did you mean `policy`?"), "{help}");
    let (message, at) = error_of("[contract.slots.pick]\nhaed = \"pick\"\n");
    assert!(message.contains("unknown key `haed`"), "{message}");
    assert_eq!(at, (2, 1));
}

#[test]
fn wrong_types_are_errors_at_the_value() {
    let (message, at) = error_of("[contract.slots.pick]\norder = \"0\"\n");
    assert_eq!(
        message,
        "`order` in [contract.slots.pick] must be an integer, found a string"
    );
    assert_eq!(at, (2, 9));
    let (message, _) = error_of("[heads.pick]\nheatmap = 64\n");
    assert!(
        message.contains("must be an array, found an integer"),
        "{message}"
    );
    let (message, _) = error_of("heads = 3\n");
    assert!(message.contains("[heads] must be a table"), "{message}");
}

#[test]
fn a_kind_mismatch_names_slot_head_and_both_kinds() {
    let (message, at) =
        error_of("[heads.trace]\nkind = \"vtg\"\n[contract.slots.place]\nhead = \"trace\"\n");
    assert_eq!(
        message,
        "slot `place` consumes a point, but head `trace` emits a trajectory \
         (a point slot accepts a point, or a heatmap through its peak)"
    );
    assert_eq!(at, (4, 8));
    let (message, _) = error_of("[contract.slots.pick]\nconsumes = \"trajectory\"\n");
    assert!(message.contains("consumes a trajectory, but head `pick` emits a heatmap"));
}

#[test]
fn text_heads_emit_their_declared_output() {
    let p = load_with(
        "[heads.trace]\nkind = \"text\"\noutput = \"trajectory\"\nwaypoints = 8\n\
         [contract.slots.approach]\nhead = \"trace\"\nconsumes = \"trajectory\"\norder = 2\n\
         template = \"trace the {source}\"\n",
    )
    .unwrap();
    assert_eq!(
        p.contract.slots[2].emits,
        TargetGeometry::Trajectory { waypoints: 8 }
    );
    let (message, _) = error_of("[heads.place]\nkind = \"text\"\noutput = \"trajectory\"\n");
    assert!(
        message.contains("head `place` emits a trajectory"),
        "{message}"
    );
    let (message, _) =
        error_of("[heads.place]\nkind = \"text\"\noutput = \"point\"\nwaypoints = 8\n");
    assert!(
        message.contains("applies only to output = \"trajectory\""),
        "{message}"
    );
    let (message, _) = error_of("[heads.place]\nkind = \"text\"\noutput = \"heatmap\"\n");
    assert!(
        message.contains("unknown text output `heatmap`"),
        "{message}"
    );
}

#[test]
fn slot_rules() {
    let (message, at) = error_of("[contract.slots.place]\norder = 0\n");
    assert_eq!(
        message,
        "slots `pick` and `place` both have order 0 in [contract.slots]"
    );
    assert_eq!(at, (2, 9));
    let (message, _) =
        error_of("[contract.slots.push]\nhead = \"place\"\nconsumes = \"point\"\norder = 5\n");
    assert!(
        message.contains("missing key `template` in [contract.slots.push]"),
        "{message}"
    );
    let (message, _) = error_of("[contract.slots.pick]\nhead = \"nope\"\n");
    assert!(
        message.contains("names head `nope`, which is not declared"),
        "{message}"
    );
    let (message, _) = error_of("[contract.slots.pick]\nconsumes = \"pose\"\n");
    assert!(
        message.contains("unknown geometry kind `pose`"),
        "{message}"
    );
}

#[test]
fn templates_are_checked_against_declared_fields() {
    let p = load_with(
        "[contract]\ntask_fields = [\"color\"]\n[contract.slots.pick]\ntemplate = \"the {color} {source}\"\n",
    )
    .unwrap();
    assert_eq!(p.contract.task_fields, ["color"]);
    assert_eq!(
        p.contract.slots[0].template.variables(),
        ["color", "source"]
    );
    let (message, at) = error_of("[contract.slots.pick]\ntemplate = \"the {color} {source}\"\n");
    assert!(
        message.contains("unknown template variable `color`"),
        "{message}"
    );
    // The caret is under `color`: after `template = "the {`.
    assert_eq!(at, (2, 18));
    let (message, _) = error_of("[contract]\ntask_fields = [\"goal\"]\n");
    assert!(
        message.contains("`goal` is a built-in template variable"),
        "{message}"
    );
}

#[test]
fn executor_sources_are_exclusive() {
    let message = error_in_one_file("[executor]\n", "[executor]\nplugin = \"libx.so\"\n");
    assert!(
        message.contains("gives both `builtin` and `plugin`"),
        "{message}"
    );
    // In a child, another source replaces the base's executor table.
    let p = load_with("[executor]\nplugin = \"libx.so\"\n").unwrap();
    assert!(matches!(&p.executor.source, ComponentSource::Plugin { .. }));
    let (message, _) = error_of("[executor]\ntimeout_ms = 5\n");
    assert!(
        message.contains("applies only to a `remote` executor"),
        "{message}"
    );
    let p = load_with("[executor]\nremote = \"pvla/executor/sim\"\n[transport]\nkind = \"lcm\"\n[transport.lcm]\nurl = \"memq://\"\n").unwrap();
    assert!(matches!(
        &p.executor.source,
        ComponentSource::Remote {
            timeout_ms: DEFAULT_REMOTE_TIMEOUT_MS,
            ..
        }
    ));
    let (message, _) = error_of(
        "[executor]\nremote = \"executors/sim\"\n[transport]\nkind = \"lcm\"\n[transport.lcm]\nurl = \"memq://\"\n",
    );
    assert!(
        message.contains("must be `pvla/executor/<name>`"),
        "{message}"
    );
}

#[test]
fn plugins_resolve_relative_to_their_file_and_check_the_hash_format() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("conf")).unwrap();
    let base = BASE.replace(
        "builtin = \"motion-planner\"",
        "plugin = \"../lib/libsim.so\"",
    );
    let path = dir.path().join("conf/p.toml");
    std::fs::write(&path, &base).unwrap();
    let p = Pipeline::load(&path).unwrap();
    let ComponentSource::Plugin { path: lib, sha256 } = &p.executor.source else {
        panic!("{:?}", p.executor.source)
    };
    assert_eq!(lib.value, dir.path().join("lib/libsim.so"));
    assert!(sha256.is_none());
    let (message, _) = error_of("[executor]\nplugin = \"x.so\"\nsha256 = \"abc\"\n");
    assert!(
        message.contains("must be 64 hexadecimal digits"),
        "{message}"
    );
}

#[test]
fn transport_settings_match_the_kind() {
    let p = load_with(
        "[transport]\nkind = \"zenoh\"\n[transport.zenoh]\nlisten = [\"tcp/127.0.0.1:7447\"]\n",
    )
    .unwrap();
    assert!(
        matches!(&p.transport, TransportSection::Zenoh { listen, .. } if listen == &["tcp/127.0.0.1:7447"])
    );
    let (message, _) = error_of(
        "[transport]\nkind = \"lcm\"\n[transport.zenoh]\nlisten = [\"tcp/127.0.0.1:7447\"]\n",
    );
    assert!(
        message.contains("[transport.zenoh] is given, but [transport] kind = \"lcm\""),
        "{message}"
    );
    let (message, _) = error_of(
        "[transport]\nkind = \"zenoh\"\n[transport.zenoh]\nconnect = [\"127.0.0.1:7447\"]\n",
    );
    assert!(message.contains("is not a Zenoh endpoint"), "{message}");
    let (message, _) =
        error_of("[transport]\nkind = \"lcm\"\n[transport.lcm]\nurl = \"239.255.76.67:7667\"\n");
    assert!(message.contains("not an LCM provider URL"), "{message}");
    let (message, _) = error_of("[transport]\nkind = \"ros\"\n");
    assert!(
        message.contains("unknown kind `ros` in [transport]"),
        "{message}"
    );
}

#[test]
fn camera_rules() {
    let message = error_in_one_file("[camera]\n", "[camera]\nfx = 600.0\n");
    assert!(message.contains("sets both `preset` and `fx`"), "{message}");
    // In a child, explicit intrinsics replace the base's preset camera whole.
    let (message, _) = error_of("[camera]\nfx = 600.0\n");
    assert!(
        message.contains("missing key `width` in [camera]"),
        "{message}"
    );
    let (message, _) = error_of("[camera]\npreset = \"kinect\"\n");
    assert!(
        message.contains("unknown camera preset `kinect`"),
        "{message}"
    );
    let (message, at) = error_of("[camera.depth]\nk = 4\n");
    assert!(message.contains("window size 4 is invalid"), "{message}");
    assert_eq!(at, (2, 5));
    let message = error_in_one_file("policy = \"window\"", "policy = \"exact\"");
    assert!(
        message.contains("`k` in [camera.depth] applies only to the window policies"),
        "{message}"
    );
    // In a child, another policy replaces the base's depth table whole.
    let p = load_with("[camera.depth]\npolicy = \"exact\"\n").unwrap();
    assert_eq!(p.camera.depth.lookup, DepthLookup::Exact);
    let (message, _) = error_of("[camera.depth]\nmin_m = 2.0\nmax_m = 1.0\n");
    assert!(
        message.contains("max must be greater than min"),
        "{message}"
    );
    let (message, _) = error_of("[camera.depth]\nmin_m = 0.1\n");
    assert!(message.contains("missing key `max_m`"), "{message}");
}

#[test]
fn run_rules() {
    for bad in ["-1", "9007199254740992"] {
        let (message, at) = error_of(&format!("[run]\nseed = {bad}\n"));
        assert!(
            message.contains("`seed` in [run] must be in 0..=9007199254740991")
                && message.contains(&format!("got {bad}")),
            "{message}"
        );
        assert_eq!(at, (2, 8));
    }
    assert_eq!(
        load_with("[run]\nseed = 9007199254740991\n")
            .unwrap()
            .run
            .seed,
        Some(MAX_JSON_SAFE_SEED)
    );
    let (message, _) = error_of("[run]\nepisodes = 0\n");
    assert!(message.contains("must be at least 1"), "{message}");
    let (message, at) = error_of("[run]\ntasks = [\"a\", \"b\", \"a\"]\n");
    assert!(message.contains("task `a` is listed twice"), "{message}");
    assert_eq!(at, (2, 20));
    let (message, _) = error_of("[run]\ntasks = []\n");
    assert!(message.contains("`tasks` in [run] is empty"), "{message}");
    let (message, _) = error_of("[run]\nsuite = \" \"\n");
    assert!(message.contains("`suite` in [run] is empty"), "{message}");
    // A suite replaces the tasks of the file it extends.
    let p = load_with("[run]\nsuite = \"instructed\"\n").unwrap();
    assert_eq!(p.run.suite.unwrap().value, "instructed");
}

#[test]
fn backbone_and_head_kinds() {
    let p = load_with("[backbone]\nkind = \"qwen2_5_vl\"\ncheckpoint = \"ckpt\"\n").unwrap();
    assert_eq!(p.backbone.kind(), "qwen2_5_vl");
    let (message, _) = error_of("[backbone]\nkind = \"qwen2_5_vl\"\n");
    assert!(
        message.contains("missing key `checkpoint` in [backbone]"),
        "{message}"
    );
    // The pre-registry key of the embedded backbone is refused by name.
    let (message, _) = error_of("[backbone]\nkind = \"embedded\"\nweights = \"w\"\n");
    assert!(message.contains("`weights`"), "{message}");
    let (message, _) = error_of("[heads.place]\nkind = \"pointer\"\n");
    assert!(
        message.contains("unknown kind `pointer` in [heads.place]"),
        "{message}"
    );
    let (message, _) = error_of("[heads.pick]\nheatmap = [1, 64]\n");
    assert!(message.contains("must be at least [2, 2]"), "{message}");
    let (message, _) = error_of("[heads.place]\nqueries = 0\n");
    assert!(
        message.contains("`queries` in [heads.place] must be at least 1"),
        "{message}"
    );
}

#[test]
fn a_missing_section_is_reported_at_the_top_of_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.toml");
    std::fs::write(&path, BASE.replace("[run]", "[old_run]")).unwrap();
    let err = Pipeline::load(&path).unwrap_err();
    // `[old_run]` is an unknown key before `[run]` is missed.
    assert!(err.to_string().contains("unknown key `old_run`"), "{err}");
    let cut = BASE.split("[run]").next().unwrap();
    std::fs::write(&path, cut).unwrap();
    let err = Pipeline::load(&path).unwrap_err();
    assert_eq!(err.to_string(), "missing [run] section");
    assert_eq!(err.location().unwrap().line_column(), (1, 1));
}
