//! The boundary types of this crate are the schema; every other form of
//! them is checked against it here:
//!
//! - the LCM types, `crates/transport/lcmtypes/*.lcm` (and so the LCM codec,
//!   which pvla-transport's tests pin to those files);
//! - the structs of the C headers in [`C_INCLUDE_DIR`] (and so `abi.rs`,
//!   which the executors' `header` test pins to the headers);
//! - the Python wire module every sidecar imports,
//!   `plugins/sidecar/pvla_sidecar.py`: the parameters of its builders and
//!   the keys its parsers return.
//!
//! The Rust field names come from the types themselves: the serde derive
//! hands every field name to `Deserializer::deserialize_struct` (and every
//! variant name to `deserialize_enum`), and [`shape_of`] asks for nothing
//! else. A field added to a Rust type and not to a form fails here, and so
//! does a form field no Rust field explains. What differs on purpose is in
//! one table, [`DIFFERENCES`], each with its reason; the rest follows the
//! forms' own conventions, written once as [`lcm_bookkeeping`] and
//! [`c_bookkeeping`].
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use serde::de::{self, Deserialize, Deserializer, Visitor};

/// Where the C headers live, relative to the workspace root.
const C_INCLUDE_DIR: &str = "crates/execution/include";
/// The C headers whose structs are boundary forms.
const C_HEADERS: &[&str] = &["pvla_executor.h", "pvla_world.h"];
/// The LCM types, relative to the workspace root.
const LCM_DIR: &str = "crates/transport/lcmtypes";
/// The Python wire module, relative to the workspace root.
const PYTHON_MODULE: &str = "plugins/sidecar/pvla_sidecar.py";

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

// -- the Rust side: field and variant names, from the serde derives ---------

/// What a `Deserialize` impl asked the probe for.
#[derive(Debug, Clone, PartialEq)]
enum Shape {
    Struct(&'static [&'static str]),
    Enum(&'static [&'static str]),
}

/// A deserializer that answers nothing: it notes what the derive asked for
/// (a struct's field names, an enum's variant names) and stops.
struct Probe<'a>(&'a mut Option<Shape>);

#[derive(Debug)]
struct Stop(String);

impl fmt::Display for Stop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Stop {}

impl de::Error for Stop {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        Stop(msg.to_string())
    }
}

impl<'de> Deserializer<'de> for Probe<'_> {
    type Error = Stop;

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Stop> {
        Err(Stop("not a plain struct or enum".into()))
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        fields: &'static [&'static str],
        _: V,
    ) -> Result<V::Value, Stop> {
        *self.0 = Some(Shape::Struct(fields));
        Err(Stop("probed".into()))
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _: &'static str,
        variants: &'static [&'static str],
        _: V,
    ) -> Result<V::Value, Stop> {
        *self.0 = Some(Shape::Enum(variants));
        Err(Stop("probed".into()))
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string
        bytes byte_buf option unit unit_struct newtype_struct seq tuple
        tuple_struct map identifier ignored_any
    }
}

fn shape_of<T: for<'de> Deserialize<'de>>() -> Shape {
    let mut shape = None;
    let _ = T::deserialize(Probe(&mut shape));
    shape.expect("the type asks for neither a struct nor an enum")
}

/// The serde field names of struct `T`, in declaration order.
fn fields_of<T: for<'de> Deserialize<'de>>() -> Vec<&'static str> {
    match shape_of::<T>() {
        Shape::Struct(f) => f.to_vec(),
        other => panic!("{} is not a struct: {other:?}", std::any::type_name::<T>()),
    }
}

/// The serde variant names of enum `T`, in declaration order.
fn variants_of<T: for<'de> Deserialize<'de>>() -> Vec<&'static str> {
    match shape_of::<T>() {
        Shape::Enum(v) => v.to_vec(),
        other => panic!("{} is not an enum: {other:?}", std::any::type_name::<T>()),
    }
}

// -- the forms ----------------------------------------------------------------

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Form {
    Lcm,
    C,
    Python,
}

/// One member of a form's struct (an LCM member, a C struct field, a Python
/// parameter or key).
#[derive(Debug, Clone)]
struct Member {
    name: String,
    /// The LCM type or the C declaration's type words.
    ty: String,
    /// LCM array dimensions (`num_steps`, `7`); for C, `["*"]` marks a pointer.
    dims: Vec<String>,
    /// The `//` comment lines just above an LCM member.
    comment: String,
}

fn member(name: &str) -> Member {
    Member {
        name: name.into(),
        ty: String::new(),
        dims: Vec::new(),
        comment: String::new(),
    }
}

/// Every `struct` of the `.lcm` files, by name (without the package).
fn lcm_structs() -> BTreeMap<String, Vec<Member>> {
    let mut out = BTreeMap::new();
    let mut files: Vec<_> = std::fs::read_dir(root().join(LCM_DIR))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "lcm"))
        .collect();
    files.sort();
    for path in files {
        let text = std::fs::read_to_string(&path).unwrap();
        let mut current: Option<(String, Vec<Member>)> = None;
        let mut comment = String::new();
        for line in text.lines().map(str::trim) {
            if let Some(c) = line.strip_prefix("//") {
                comment.push_str(c.trim());
                comment.push(' ');
            } else if let Some(name) = line.strip_prefix("struct ") {
                current = Some((name.trim().to_string(), Vec::new()));
                comment.clear();
            } else if line == "}" {
                let (name, members) = current.take().expect("`}` outside a struct");
                out.insert(name, members);
            } else if let (Some(decl), Some((_, members))) =
                (line.strip_suffix(';'), current.as_mut())
            {
                let (ty, rest) = decl.split_once(char::is_whitespace).unwrap();
                let rest = rest.trim();
                let (name, dims) = rest.split_once('[').unwrap_or((rest, ""));
                let dims = dims
                    .split(['[', ']'])
                    .map(str::trim)
                    .filter(|d| !d.is_empty())
                    .map(String::from)
                    .collect();
                members.push(Member {
                    name: name.trim().into(),
                    ty: ty.into(),
                    dims,
                    comment: std::mem::take(&mut comment),
                });
            } else if line.is_empty() || line.starts_with("package") || line == "{" {
                comment.clear();
            }
        }
    }
    out
}

/// The C headers' text, comments removed.
fn c_source() -> String {
    let mut text = String::new();
    for h in C_HEADERS {
        let path = root().join(C_INCLUDE_DIR).join(h);
        text.push_str(&std::fs::read_to_string(&path).unwrap_or_else(|e| {
            panic!("{}: {e}", path.display());
        }));
        text.push('\n');
    }
    let mut out = String::new();
    let mut rest = text.as_str();
    while let Some(start) = rest.find("/*") {
        out.push_str(&rest[..start]);
        let end = rest[start..].find("*/").expect("unterminated comment");
        rest = &rest[start + end + 2..];
    }
    out.push_str(rest);
    out
}

/// Every `typedef struct Name { ... } Name;` of the C headers, by name;
/// function-pointer members (vtables) are left out.
fn c_structs() -> BTreeMap<String, Vec<Member>> {
    let text = c_source();
    let mut out = BTreeMap::new();
    let mut rest = text.as_str();
    while let Some(at) = rest.find("typedef struct ") {
        rest = &rest[at + "typedef struct ".len()..];
        let (name, body) = rest.split_once('{').unwrap();
        let (body, after) = body.split_once('}').unwrap();
        rest = after;
        let mut members = Vec::new();
        for decl in body.split(';').map(str::trim).filter(|d| !d.is_empty()) {
            if decl.contains("(*") {
                continue;
            }
            // `const float *depth`, `uint32_t width, height`, `double p[3]`.
            let mut declarators = decl.split(',');
            let first = declarators.next().unwrap();
            let split = first
                .rfind(|c: char| c.is_whitespace() || c == '*')
                .unwrap();
            let ty = first[..split].trim().to_string();
            for d in std::iter::once(&first[split..]).chain(declarators) {
                let pointer = d.contains('*') || ty.ends_with('*');
                let d = d.trim().trim_start_matches('*').trim();
                let (name, dims) = d.split_once('[').unwrap_or((d, ""));
                let mut dims: Vec<String> = dims
                    .split(['[', ']'])
                    .filter(|x| !x.trim().is_empty())
                    .map(|x| x.trim().to_string())
                    .collect();
                if pointer {
                    dims.insert(0, "*".into());
                }
                members.push(Member {
                    name: name.trim().into(),
                    ty: ty.trim_end_matches('*').trim().into(),
                    dims,
                    comment: String::new(),
                });
            }
        }
        out.insert(name.trim().to_string(), members);
    }
    out
}

// -- what the forms carry beside the Rust fields, by their own conventions ----

/// LCM bookkeeping: a member used as another's array dimension is a count
/// (`num_steps`), `has_<p>` is the presence flag of an optional Rust field
/// (named `p`, or `p_...`: `has_orientation` flags `orientation_xyzw`), and
/// a message's `header_t header` is the envelope's, not the body's.
fn lcm_bookkeeping(members: &[Member], m: &Member) -> bool {
    members.iter().any(|o| o.dims.contains(&m.name))
        || (m.ty == "boolean" && m.name.starts_with("has_"))
        || (m.ty == "header_t" && m.name == "header")
}

/// C bookkeeping: `has_<p>` flags, as in LCM; `<p>_len`, `<p>_count`,
/// `<p>_width`, `<p>_height` give the size of the pointer member `p` (or,
/// for `target_count`, of `targets`).
fn c_bookkeeping(members: &[Member], m: &Member) -> bool {
    if m.name.starts_with("has_") && m.ty.ends_with("uint32_t") {
        return true;
    }
    ["_len", "_count", "_width", "_height"]
        .iter()
        .any(|suffix| {
            m.name.strip_suffix(suffix).is_some_and(|p| {
                members.iter().any(|o| {
                    o.dims.first().is_some_and(|d| d == "*")
                        && (o.name == p || o.name == format!("{p}s"))
                })
            })
        })
}

/// How a Rust field appears in a form, where it is not a member of its own
/// name (C: nor `<name>_json`, a field that crosses as JSON text).
#[derive(Clone, Copy)]
enum Carried {
    /// As these members.
    As(&'static [&'static str]),
    /// A nested struct's fields inlined into the outer one, each as
    /// `prefix` + its name, its `data` array as `data`.
    Inlined {
        fields: fn() -> Vec<&'static str>,
        prefix: &'static str,
        data: &'static str,
    },
    /// Not carried by this form.
    Not,
}

/// An intended difference between a Rust type and one of its forms.
struct Difference {
    form: Form,
    rust_type: &'static str,
    /// The Rust field, or `None` for a member of the form without one.
    field: Option<&'static str>,
    carried: Carried,
    why: &'static str,
}

const fn differ(
    form: Form,
    rust_type: &'static str,
    field: &'static str,
    carried: Carried,
    why: &'static str,
) -> Difference {
    Difference {
        form,
        rust_type,
        field: Some(field),
        carried,
        why,
    }
}

const RGB: Carried = Carried::Inlined {
    fields: fields_of::<pvla_interface::RgbImage>,
    prefix: "rgb_",
    data: "rgb",
};
const DEPTH: Carried = Carried::Inlined {
    fields: fields_of::<pvla_interface::DepthImage>,
    prefix: "depth_",
    data: "depth",
};
const META: &str = "the C observation's metadata crosses as one JSON object, \
                    {camera, robot, instruction, fields} (pvla_executor.h)";

/// Every difference a form has on purpose. Anything else that differs is a
/// form that has fallen behind (or ahead of) the Rust type.
const DIFFERENCES: &[Difference] = &[
    differ(
        Form::Lcm,
        "ExecuteStep",
        "plans",
        Carried::Not,
        "a planner executor served over LCM reports no per-segment statuses \
         (crates/transport/README.md, execute_result_t)",
    ),
    differ(
        Form::Lcm,
        "ExecuteStep",
        "observe_next",
        Carried::Not,
        "an executor served over LCM that wants observations after step 0 \
         describes observe_every_step (crates/transport/README.md)",
    ),
    differ(
        Form::Lcm,
        "ExecuteStep",
        "timings",
        Carried::Inlined {
            fields: fields_of::<pvla_interface::ExecutionTimings>,
            prefix: "",
            data: "",
        },
        "the two timings are plain members of execute_result_t",
    ),
    differ(
        Form::Lcm,
        "Observation",
        "rgb",
        RGB,
        "the image's size and bytes are members of observation_data_t",
    ),
    differ(
        Form::Lcm,
        "Observation",
        "depth",
        DEPTH,
        "the depth image's size and values are members of observation_data_t",
    ),
    differ(
        Form::Lcm,
        "Observation",
        "fields",
        Carried::As(&["field_keys", "field_values"]),
        "LCM has no maps: two parallel arrays, sorted by key",
    ),
    differ(
        Form::Lcm,
        "Evaluation",
        "facts",
        Carried::As(&["fact_names", "fact_values"]),
        "LCM has no maps: two parallel arrays, sorted by name",
    ),
    differ(
        Form::C,
        "Observation",
        "rgb",
        Carried::Inlined {
            fields: fields_of::<pvla_interface::RgbImage>,
            prefix: "",
            data: "rgb",
        },
        "the RGB buffer is a pointer with its width and height beside it",
    ),
    differ(
        Form::C,
        "Observation",
        "depth",
        DEPTH,
        "the depth buffer is a pointer (NULL when absent) with its size",
    ),
    differ(
        Form::C,
        "Observation",
        "camera",
        Carried::As(&["meta_json"]),
        META,
    ),
    differ(
        Form::C,
        "Observation",
        "robot",
        Carried::As(&["meta_json"]),
        META,
    ),
    differ(
        Form::C,
        "Observation",
        "instruction",
        Carried::As(&["meta_json"]),
        META,
    ),
    differ(
        Form::C,
        "Observation",
        "fields",
        Carried::As(&["meta_json"]),
        META,
    ),
    Difference {
        form: Form::Python,
        rust_type: "*Command",
        field: None,
        carried: Carried::As(&["type"]),
        why: "a command's serde tag, `type`, which the parser keeps",
    },
];

/// Where a Rust boundary type lives in one form.
#[derive(Clone, Copy)]
enum Place {
    /// These structs (LCM, C), or this builder or parser (Python).
    At(&'static [&'static str]),
    /// A parser of the Python module, called with the Rust type's JSON.
    Parses(&'static str, fn() -> serde_json::Value),
    /// The form does not carry the type on its own, for this reason.
    Not(&'static str),
}
use Place::{At, Not, Parses};

struct Boundary {
    rust: &'static str,
    fields: fn() -> Vec<&'static str>,
    lcm: Place,
    c: Place,
    python: Place,
}

const JSON_IN_C: Place =
    Not("crosses the C ABI as JSON text of the serde form (pvla_executor.h, pvla_world.h)");
const NOT_IN_SIDECARS: Place = Not("no sidecar reads or writes it");
const DESCRIPTION: Place = Not("descriptions cross LCM as JSON text (description_t.json)");

macro_rules! boundary {
    ($t:ident, lcm: $l:expr, c: $c:expr, python: $p:expr) => {
        Boundary {
            rust: stringify!($t),
            fields: fields_of::<pvla_interface::$t>,
            lcm: $l,
            c: $c,
            python: $p,
        }
    };
}

fn command_json(c: pvla_interface::Command) -> serde_json::Value {
    serde_json::to_value(c).unwrap()
}

/// Every struct of this crate that crosses a boundary, and where it lives
/// in each form.
fn boundaries() -> Vec<Boundary> {
    use pvla_interface::*;
    vec![
        boundary!(Heatmap, lcm: At(&["heatmap_t"]),
            c: Not("inside PvlaSlotTarget: `heatmap` with `heatmap_height`, `heatmap_width`"),
            python: NOT_IN_SIDECARS),
        boundary!(SlotTarget, lcm: At(&["slot_target_t"]), c: At(&["PvlaSlotTarget"]),
            python: Not("the sidecars' policies take the observation, not the slot targets")),
        boundary!(GraspPose, lcm: At(&["grasp_t"]), c: At(&["PvlaGraspPose"]),
            python: Not("the LIBERO world offers no grasp hint; the policies take no grasp")),
        boundary!(Pose, lcm: At(&["pose_t"]), c: JSON_IN_C, python: At(&["pose"])),
        boundary!(RobotState, lcm: At(&["robot_state_t"]), c: JSON_IN_C, python: At(&["robot"])),
        boundary!(SceneBox, lcm: At(&["scene_box_t"]), c: JSON_IN_C,
            python: Not("the LIBERO world writes its boxes in world.py (needs LIBERO to run)")),
        boundary!(CollisionWorld, lcm: At(&["collision_world_t"]), c: JSON_IN_C,
            python: NOT_IN_SIDECARS),
        boundary!(ExecuteRequest, lcm: At(&["execute_request_t"]), c: At(&["PvlaExecuteRequest"]),
            python: Not("the NORA sidecar reads only the observation's rgb and instruction")),
        boundary!(ExecuteStep, lcm: At(&["execute_result_t"]), c: JSON_IN_C,
            python: At(&["execute_step"])),
        boundary!(SegmentPlan, lcm: Not("ExecuteStep.plans is not carried over LCM"),
            c: JSON_IN_C, python: NOT_IN_SIDECARS),
        boundary!(Failure, lcm: At(&["failure_t"]), c: JSON_IN_C, python: NOT_IN_SIDECARS),
        boundary!(JointTrajectory, lcm: At(&["joint_trajectory_t"]), c: JSON_IN_C,
        python: Parses("command", || command_json(Command::JointTrajectory(JointTrajectory {
            joint_names: vec!["a".into()],
            dt: 0.1,
            positions: vec![vec![0.0]],
        })))),
        boundary!(ExecutionTimings, lcm: Not("inlined in execute_result_t (see ExecuteStep)"),
            c: JSON_IN_C, python: NOT_IN_SIDECARS),
        boundary!(ExecuteOutcome, lcm: Not("episode records only: it crosses no boundary"),
            c: Not("episode records only"), python: Not("episode records only")),
        boundary!(EpisodeSpec, lcm: At(&["episode_spec_t"]), c: JSON_IN_C,
            python: Parses("episode_spec", || serde_json::to_value(EpisodeSpec {
                task: "t".into(),
                episode: 1,
                seed: Some(2),
            }).unwrap())),
        boundary!(RgbImage, lcm: Not("inlined in observation_data_t (see Observation)"),
            c: Not("inlined in the observation structs (see Observation)"),
            python: Not("the observation builder takes the image as a numpy array")),
        boundary!(DepthImage, lcm: Not("inlined in observation_data_t (see Observation)"),
            c: Not("inlined in the observation structs (see Observation)"),
            python: Not("the observation builder takes the depth as a numpy array")),
        boundary!(CameraModel, lcm: At(&["camera_model_t"]), c: JSON_IN_C,
            python: At(&["camera"])),
        boundary!(Observation, lcm: At(&["observation_data_t"]),
            c: At(&["PvlaObservationView", "PvlaObservationOut"]), python: At(&["observation"])),
        boundary!(ConsumedSlot, lcm: DESCRIPTION, c: JSON_IN_C,
            python: Not("written as a plain dict inside a description")),
        boundary!(ExecutorDescription, lcm: DESCRIPTION, c: JSON_IN_C,
            python: At(&["executor_description"])),
        boundary!(WorldDescription, lcm: DESCRIPTION, c: JSON_IN_C,
            python: Not("the LIBERO world writes its description in world.py (needs LIBERO to run)")),
        boundary!(ApplyReport, lcm: At(&["apply_report_t"]), c: JSON_IN_C,
            python: At(&["apply_report"])),
        boundary!(Evaluation, lcm: At(&["evaluation_t"]), c: JSON_IN_C,
            python: Not("the LIBERO world writes its evaluation in world.py (needs LIBERO to run)")),
        boundary!(GripperCommand, lcm: At(&["gripper_command_t"]), c: JSON_IN_C,
        python: Parses("command", || command_json(Command::Gripper(GripperCommand {
            action: GripperAction::Open,
            force_limit_n: Some(5.0),
            opening_m: Some(0.04),
        })))),
        boundary!(EndEffectorDeltas, lcm: At(&["end_effector_deltas_t"]), c: JSON_IN_C,
        python: Parses("command", || command_json(Command::EndEffectorDeltas(EndEffectorDeltas {
            rate_hz: 5.0,
            actions: vec![[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]],
        })))),
        boundary!(JointVelocities, lcm: At(&["joint_velocities_t"]), c: JSON_IN_C,
        python: Parses("command", || command_json(Command::JointVelocities(JointVelocities {
            rate_hz: 15.0,
            joint_names: vec!["a".into()],
            velocities: vec![vec![0.1]],
            gripper: vec![1.0],
        })))),
    ]
}

/// Types of this crate that are not structs with a form of their own.
const NOT_STRUCTS: &[(&str, &str)] = &[
    (
        "Command",
        "a tagged union: its variants are checked as CommandKind, their bodies as structs",
    ),
    ("InterfaceError", "an error, not boundary data"),
];

// -- the comparison -----------------------------------------------------------

/// What differs between the Rust fields of `rust_type` and the members of
/// one form's struct, beyond the intended differences: one line per problem.
fn compare(
    form: Form,
    rust_type: &str,
    rust_fields: &[&str],
    place: &str,
    members: &[Member],
    bookkeeping: fn(&[Member], &Member) -> bool,
) -> Vec<String> {
    let mut problems = Vec::new();
    let names: BTreeSet<&str> = members.iter().map(|m| m.name.as_str()).collect();
    let mut used: BTreeSet<String> = BTreeSet::new();
    let differences = |field: Option<&str>| -> Vec<&'static Difference> {
        DIFFERENCES
            .iter()
            .filter(|d| {
                d.form == form
                    && d.field == field
                    && (d.rust_type == rust_type
                        || (d.rust_type == "*Command" && place == "command"))
            })
            .collect()
    };
    let mut need = |name: String, why: &str, used: &mut BTreeSet<String>| {
        if names.contains(name.as_str()) {
            used.insert(name);
        } else {
            problems.push(format!(
                "{form:?} {place}: no member `{name}` for {rust_type}.{why}"
            ));
        }
    };
    for &field in rust_fields {
        match differences(Some(field)).first().map(|d| d.carried) {
            Some(Carried::Not) => {}
            Some(Carried::As(carried)) => {
                for c in carried {
                    need((*c).to_string(), field, &mut used);
                }
            }
            Some(Carried::Inlined {
                fields,
                prefix,
                data,
            }) => {
                for inner in fields() {
                    let name = if inner == "data" {
                        data.to_string()
                    } else {
                        format!("{prefix}{inner}")
                    };
                    need(name, &format!("{field}.{inner}"), &mut used);
                }
            }
            None if form == Form::C && names.contains(format!("{field}_json").as_str()) => {
                used.insert(format!("{field}_json"));
            }
            None => need(field.to_string(), field, &mut used),
        }
    }
    for m in members {
        if used.contains(&m.name) || bookkeeping(members, m) {
            continue;
        }
        let intended = differences(None).iter().any(|d| match d.carried {
            Carried::As(c) => c.contains(&m.name.as_str()),
            _ => false,
        });
        if !intended {
            problems.push(format!(
                "{form:?} {place}: member `{}` has no field in {rust_type} ({})",
                m.name,
                rust_fields.join(", ")
            ));
        }
    }
    // A presence flag must flag a field that is there.
    for m in members.iter().filter(|m| bookkeeping(members, m)) {
        if let Some(p) = m.name.strip_prefix("has_") {
            let flagged = rust_fields
                .iter()
                .any(|f| *f == p || f.starts_with(&format!("{p}_")));
            if !flagged {
                problems.push(format!(
                    "{form:?} {place}: `{}` flags no field of {rust_type} ({})",
                    m.name,
                    rust_fields.join(", ")
                ));
            }
        }
    }
    problems
}

fn no_bookkeeping(_: &[Member], _: &Member) -> bool {
    false
}

fn check_structs(
    form: Form,
    structs: &BTreeMap<String, Vec<Member>>,
    pick: fn(&Boundary) -> Place,
    bookkeeping: fn(&[Member], &Member) -> bool,
    extra: &[&str],
) -> Vec<String> {
    let mut problems = Vec::new();
    for b in boundaries() {
        let At(places) = pick(&b) else { continue };
        let mut fields = (b.fields)();
        fields.extend_from_slice(extra);
        for place in places {
            match structs.get(*place) {
                Some(members) => {
                    problems.extend(compare(form, b.rust, &fields, place, members, bookkeeping))
                }
                None => problems.push(format!("{form:?}: no struct {place} (for {})", b.rust)),
            }
        }
    }
    problems
}

fn assert_none(problems: Vec<String>) {
    assert!(
        problems.is_empty(),
        "the boundary forms disagree with pvla-interface (fix the form, or add the \
         difference to DIFFERENCES with its reason):\n  {}",
        problems.join("\n  ")
    );
}

#[test]
fn the_lcm_types_carry_every_field() {
    assert_none(check_structs(
        Form::Lcm,
        &lcm_structs(),
        |b| b.lcm,
        lcm_bookkeeping,
        &[],
    ));
}

#[test]
fn the_c_structs_carry_every_field() {
    assert_none(check_structs(
        Form::C,
        &c_structs(),
        |b| b.c,
        c_bookkeeping,
        &[],
    ));
}

/// The check fails when the Rust side has a field a form lacks: here an
/// extra field stands for one added to every type.
#[test]
fn a_field_only_in_rust_fails_every_form() {
    let lcm = check_structs(
        Form::Lcm,
        &lcm_structs(),
        |b| b.lcm,
        lcm_bookkeeping,
        &["added"],
    );
    assert!(
        lcm.iter()
            .any(|p| p.contains("grasp_t: no member `added` for GraspPose")),
        "{lcm:#?}"
    );
    let c = check_structs(Form::C, &c_structs(), |b| b.c, c_bookkeeping, &["added"]);
    assert!(
        c.iter()
            .any(|p| p.contains("PvlaGraspPose: no member `added` for GraspPose")),
        "{c:#?}"
    );
    if let Some(python) = python_forms(&["added"]) {
        assert!(
            python
                .iter()
                .any(|p| p.contains("observation: no member `added` for Observation")),
            "{python:#?}"
        );
        assert!(
            python
                .iter()
                .any(|p| p.contains("command: no member `added` for GripperCommand")),
            "{python:#?}"
        );
    }
    // And a form member without a Rust field: the LCM grasp without `yaw`.
    let mut grasp = lcm_structs()["grasp_t"].clone();
    grasp.push(member("roll"));
    let fields: Vec<&str> = fields_of::<pvla_interface::GraspPose>();
    let problems = compare(
        Form::Lcm,
        "GraspPose",
        &fields,
        "grasp_t",
        &grasp,
        lcm_bookkeeping,
    );
    assert_eq!(
        problems,
        [format!(
            "Lcm grasp_t: member `roll` has no field in GraspPose ({})",
            fields.join(", ")
        )]
    );
}

#[test]
fn every_type_of_the_crate_is_placed() {
    let mut declared = BTreeSet::new();
    for file in std::fs::read_dir(root().join("crates/interface/src")).unwrap() {
        let text = std::fs::read_to_string(file.unwrap().path()).unwrap();
        for line in text.lines().map(str::trim) {
            for prefix in ["pub struct ", "pub enum "] {
                if let Some(rest) = line.strip_prefix(prefix) {
                    let name: String = rest
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_')
                        .collect();
                    declared.insert(name);
                }
            }
        }
    }
    let placed: BTreeSet<String> = boundaries()
        .iter()
        .map(|b| b.rust)
        .chain(ENUMS.iter().map(|e| e.rust))
        .chain(NOT_STRUCTS.iter().map(|(n, _)| *n))
        .map(String::from)
        .collect();
    let unplaced: Vec<_> = declared.difference(&placed).collect();
    assert!(
        unplaced.is_empty(),
        "pvla-interface types with no entry in tests/forms.rs (boundaries(), ENUMS or \
         NOT_STRUCTS): {unplaced:?}"
    );
    let stale: Vec<_> = placed.difference(&declared).collect();
    assert!(
        stale.is_empty(),
        "entries for types that are gone: {stale:?}"
    );
}

// -- enumerations -------------------------------------------------------------

/// Where an enumeration's names live in the forms: LCM as `int8_t` codes
/// documented in the member's comment (`0 grasp, 1 transfer, ...`) or, for
/// a string member, as the quoted names; C as `#define <prefix><NAME> <i>u`;
/// Python as a tuple constant of the module.
struct Enumeration {
    rust: &'static str,
    variants: fn() -> Vec<&'static str>,
    lcm: Option<(&'static str, &'static str)>,
    c: Option<&'static str>,
    python: Option<&'static str>,
}

macro_rules! enumeration {
    ($t:ident, lcm: $l:expr, c: $c:expr, python: $p:expr) => {
        Enumeration {
            rust: stringify!($t),
            variants: variants_of::<pvla_interface::$t>,
            lcm: $l,
            c: $c,
            python: $p,
        }
    };
}

const ENUMS: &[Enumeration] = &[
    enumeration!(GeometryKind, lcm: Some(("slot_target_t", "kind")), c: Some("PVLA_KIND_"), python: None),
    enumeration!(GraspSource, lcm: Some(("grasp_t", "source")), c: Some("PVLA_GRASP_"), python: None),
    enumeration!(CollisionSource, lcm: Some(("collision_world_t", "source")), c: None, python: None),
    enumeration!(FailureStage, lcm: Some(("failure_t", "stage")), c: None, python: None),
    enumeration!(GripperAction, lcm: Some(("gripper_command_t", "action")), c: None,
        python: Some("GRIPPER_ACTIONS")),
    enumeration!(CommandKind, lcm: Some(("command_data_t", "kind")), c: None,
        python: Some("COMMAND_TYPES")),
    enumeration!(ExecutorKind, lcm: None, c: None, python: Some("EXECUTOR_KINDS")),
];

/// The names an LCM member's comment gives its codes, in code order.
fn lcm_codes(comment: &str, string_member: bool) -> Vec<String> {
    if string_member {
        return comment
            .split('"')
            .skip(1)
            .step_by(2)
            .map(String::from)
            .collect();
    }
    let words: Vec<&str> = comment
        .split([',', '.', ' '])
        .filter(|w| !w.is_empty())
        .collect();
    let mut codes = BTreeMap::new();
    for pair in words.windows(2) {
        if let Ok(code) = pair[0].parse::<u32>() {
            codes.insert(code, pair[1].to_string());
        }
    }
    codes.into_values().collect()
}

#[test]
fn the_enumerations_name_every_variant() {
    let lcm = lcm_structs();
    let c = c_source();
    let mut problems = Vec::new();
    for e in ENUMS {
        let want: Vec<String> = (e.variants)().iter().map(|v| v.to_string()).collect();
        if let Some((s, m)) = e.lcm {
            let member = lcm[s].iter().find(|x| x.name == m).unwrap();
            let got = lcm_codes(&member.comment, member.ty == "string");
            if got != want {
                problems.push(format!(
                    "Lcm {s}.{m} documents {got:?}, {} has {want:?}",
                    e.rust
                ));
            }
        }
        if let Some(prefix) = e.c {
            for (i, v) in want.iter().enumerate() {
                let define = format!("#define {prefix}{} {i}u", v.to_uppercase());
                if !c.contains(&define) {
                    problems.push(format!("C: no `{define}` for {}", e.rust));
                }
            }
            let count = c.matches(&format!("#define {prefix}")).count();
            if count != want.len() {
                problems.push(format!(
                    "C: {count} {prefix}* defines, {} has {} variants",
                    e.rust,
                    want.len()
                ));
            }
        }
    }
    // The tagged union carries one array per command kind.
    let arrays: Vec<String> = lcm["command_data_t"]
        .iter()
        .filter(|m| !lcm_bookkeeping(&lcm["command_data_t"], m) && m.name != "kind")
        .map(|m| m.name.clone())
        .collect();
    let kinds: Vec<String> = variants_of::<pvla_interface::CommandKind>()
        .iter()
        .map(|v| v.to_string())
        .collect();
    if arrays != kinds {
        problems.push(format!(
            "Lcm command_data_t has arrays {arrays:?}, CommandKind {kinds:?}"
        ));
    }
    if let Some(python) = python_report(&[]) {
        for e in ENUMS {
            let Some(constant) = e.python else { continue };
            let got = &python["constants"][constant];
            let want = serde_json::to_value((e.variants)()).unwrap();
            if *got != want {
                problems.push(format!("Python {constant} is {got}, {} has {want}", e.rust));
            }
        }
    }
    assert_none(problems);
}

// -- the Python module ----------------------------------------------------------

const PYTHON_INSTALL: &str = "python3 -m pip install msgpack==1.2.4";

/// Reads the Python module's forms: each builder's parameters, each
/// parser's keys for the Rust JSON of a sample (`extra` keys added to every
/// sample), each enumeration constant. `None` when python3 cannot import
/// the module (skipped loudly; a failure under CI=true).
fn python_report(extra: &[&str]) -> Option<serde_json::Value> {
    let mut builders = Vec::new();
    let mut parsers = Vec::new();
    for b in boundaries() {
        match b.python {
            At(names) => builders.extend(names.iter().map(|n| n.to_string())),
            Parses(name, sample) => {
                let mut body = sample();
                for k in extra {
                    body[*k] = serde_json::json!(0.0);
                }
                parsers.push(serde_json::json!([b.rust, name, body]));
            }
            Not(_) => {}
        }
    }
    let constants: Vec<_> = ENUMS.iter().filter_map(|e| e.python).collect();
    let request = serde_json::json!({
        "module": root().join(PYTHON_MODULE),
        "builders": builders,
        "parsers": parsers,
        "constants": constants,
    });
    let script = r#"
import inspect, json, os, sys
request = json.load(sys.stdin)
sys.path.insert(0, os.path.dirname(request["module"]))
import pvla_sidecar as m
out = {"builders": {}, "parsers": {}, "constants": {}}
for name in request["builders"]:
    out["builders"][name] = list(inspect.signature(getattr(m, name)).parameters)
for rust, name, body in request["parsers"]:
    try:
        out["parsers"][rust] = sorted(getattr(m, name)(body))
    except Exception as e:
        out["parsers"][rust] = f"{type(e).__name__}: {e}"
for name in request["constants"]:
    out["constants"][name] = list(getattr(m, name))
print(json.dumps(out))
"#;
    let child = Command::new("python3")
        .args(["-c", script])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn();
    let output = child.and_then(|mut child| {
        use std::io::Write;
        child
            .stdin
            .take()
            .unwrap()
            .write_all(request.to_string().as_bytes())?;
        child.wait_with_output()
    });
    let ok = output.as_ref().is_ok_and(|o| o.status.success());
    if !ok {
        let why = match &output {
            Ok(o) => String::from_utf8_lossy(&o.stderr).into_owned(),
            Err(e) => e.to_string(),
        };
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!(
                "python3 cannot read {PYTHON_MODULE}, mandatory under CI=true ({PYTHON_INSTALL}): {why}"
            );
        }
        eprintln!(
            "\n!!!!!!!! SKIPPED the Python forms: python3 cannot read {PYTHON_MODULE} \
             ({PYTHON_INSTALL}): {why} !!!!!!!!\n"
        );
        return None;
    }
    Some(serde_json::from_slice(&output.unwrap().stdout).unwrap())
}

/// The Python forms' problems, `extra` fields added to every Rust type.
fn python_forms(extra: &[&str]) -> Option<Vec<String>> {
    let report = python_report(extra)?;
    let mut problems = Vec::new();
    for b in boundaries() {
        let mut fields = (b.fields)();
        fields.extend_from_slice(extra);
        let (name, got) = match b.python {
            At(names) => (names[0], &report["builders"][names[0]]),
            Parses(name, _) => (name, &report["parsers"][b.rust]),
            Not(_) => continue,
        };
        let Some(keys) = got.as_array() else {
            problems.push(format!("Python {name} ({}): {got}", b.rust));
            continue;
        };
        let members: Vec<Member> = keys.iter().map(|k| member(k.as_str().unwrap())).collect();
        problems.extend(compare(
            Form::Python,
            b.rust,
            &fields,
            name,
            &members,
            no_bookkeeping,
        ));
    }
    Some(problems)
}

#[test]
fn the_python_module_carries_every_field() {
    if let Some(problems) = python_forms(&[]) {
        assert_none(problems);
    }
}

#[test]
fn every_difference_says_why_and_is_used() {
    for b in boundaries() {
        for (form, place) in [("LCM", b.lcm), ("C", b.c), ("Python", b.python)] {
            if let Not(why) = place {
                assert!(
                    why.len() > 10,
                    "{}: say why {form} does not carry it",
                    b.rust
                );
            }
        }
    }
    for d in DIFFERENCES {
        assert!(d.why.len() > 20, "{}: give the reason", d.rust_type);
        let known = d.rust_type == "*Command"
            || boundaries().iter().any(|b| {
                b.rust == d.rust_type && d.field.is_none_or(|f| (b.fields)().contains(&f))
            });
        assert!(
            known,
            "DIFFERENCES names {}.{:?}, which is not a field",
            d.rust_type, d.field
        );
    }
}
