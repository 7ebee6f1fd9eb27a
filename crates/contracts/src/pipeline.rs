//! The pipeline file: its schema, and loading it into a validated [`Pipeline`].
//!
//! A pipeline is one TOML file, optionally composed from others with
//! `extends`. Sections and keys (every key not listed is an error; a value
//! of the wrong type is an error at the value):
//!
//! | section | keys |
//! |---|---|
//! | `[backbone]` | `kind`, a registered backbone (`embedded`: the model directory `pvla train` writes, with model.json, tokenizer.json and one safetensors file per part; `qwen2_5_vl`: a Hugging Face checkpoint directory), `checkpoint`, its directory, and optionally `heads`, typed heads trained on that backbone frozen (the directory `pvla train` writes with `heads.json`) |
//! | `[heads.<name>]` | `kind` and its settings: `pointing`: `queries`, `lora`; `ofg`: `heatmap = [H_o, W_o]` (required), `queries`, `lora`; `vtg`: `waypoints`, `lora`; `attention`: `lora`; `text`: `output = "point" \| "trajectory"` (required), `waypoints` (trajectory only), `max_new_tokens`, `lora` |
//! | `[contract]` | `task_fields`: names of extra template variables the episodes provide |
//! | `[contract.slots.<name>]` | `head` (a declared head), `consumes = "point" \| "heatmap" \| "trajectory"`, `order` (execution order, unique), `template` (optional for `pick` and `place`, which default to the paper's T_pick / T_place), `lift = "point" \| "compact_top" \| "footprint_centre"` (optional, default `point`: how the image point becomes the robot-frame target, see [`SlotLift`]), `lift_radius_m` (with `footprint_centre` only: how far around the point the goal is looked for; default `[grasp] support_radius_m`) |
//! | `[camera]` | `preset = "simpler_env_3rd_view"`, or `width`, `height`, `fx`, `fy`, `cx`, `cy` and `[camera.robot_from_camera]` with `translation` and `rotation_xyzw` or `rotation_wxyz` |
//! | `[camera.depth]` | `policy = "exact" \| "window" \| "exact_or_window"`, `k` (odd window size, window policies), `min_m` and `max_m` (both or neither) |
//! | `[world]` (optional, default `builtin = "widowx-sim"`) | exactly one of `builtin`, `plugin` (with optional `sha256`), `remote = "pvla/world/<name>"` (with optional `timeout_ms`); `config`: a free table passed to the world as JSON |
//! | `[executor]` | exactly one of `builtin = "<name>"`, `plugin = "<path>"` (with optional `sha256`), `remote = "pvla/executor/<name>"` (with optional `timeout_ms`, default 10 000); `config`: a free table passed to the executor as JSON; `collision = "depth" \| "simulator" \| "none"` (default `depth`: obstacles built from the depth image); `max_calls` (executor calls per episode, default 2000) |
//! | `[grasp]` (optional) | the gripper's numbers for the grasp from perception (`pvla_geometry::GraspOptions`; unset keys keep its WidowX 250s defaults): `max_opening_m`, `opening_margin_m`, `compact_extent_m`, `pad_reach_m` (how far below the pinch the pads reach: the width is measured on what they close on; default: every point), `max_grasp_depth_m`, `grasp_height_fraction`, `local_radius_m`, `max_object_height_m`, `support_radius_m` (how far around the point the depth is read: past an object's far side, for its footprint centre), and the hand's box above the fingers, whose clearance the grasp keeps from neighbours: `hand_half_length_m` (0: not checked), `hand_half_width_m`, `hand_height_m`; `release_over = "pinch" \| "object_centre"` (default `pinch`: see [`ReleaseOver`]) |
//! | `[transport]` (optional, default local) | `kind = "local" \| "zenoh" \| "lcm"`; `[transport.zenoh]`: `listen`, `connect` (endpoints such as `tcp/127.0.0.1:7447`), `config_file`; `[transport.lcm]`: `url` (`udpm://...`, `memq://`) |
//! | `[run]` | `tasks` (task keys) or `suite` (one of the world's named task lists, e.g. `instructed`; given, it replaces `tasks`, so a pipeline can extend one that lists tasks), `episodes` (per task), `seed` (optional: randomized layouts from this seed instead of the canonical ones), `output` (directory) |
//!
//! Defaults where a key is optional: `queries = 8` (the paper's best),
//! `waypoints = 8` (T = 8), `max_new_tokens = 256`, no LoRA, no depth range
//! (any positive depth). `pvla check` prints every resolved value.
//!
//! **Composition.** `extends = "base.toml"` (relative to the file that says
//! it) loads the base first and overlays the file on it: tables merge key by
//! key, other values (arrays too) are replaced. Where the two choose
//! different variants of a table (another head or transport `kind`, another
//! depth `policy`, another executor source, a preset camera against an
//! explicit one) the file's table replaces the base's whole, so an ablation
//! that turns an OFG head into an attention head writes only
//! `[heads.pick] kind = "attention"`. Chains are allowed; a cycle is an error
//! naming the chain. Every value keeps the file it was written in, so an
//! error points into the right file of the chain.
//!
//! **Paths** are relative to the file that wrote them.
//!
//! **Later checks.** Every check that needs only the file happens here;
//! values that a later stage validates against something the file cannot
//! know (the built-in executors linked into a binary, a plugin on disk, the
//! task keys an executor offers) are kept [`Located`], so that stage reports
//! them at their place in the file, e.g.
//! [`ContractsError::at`]`(&name.at, "unknown built-in executor")`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::camera::{self, CameraSetup};
use crate::document::{self, Node, Value};
use crate::error::{ContractsError, PipelineDiagnostic};
use crate::heads::{
    DEFAULT_MAX_NEW_TOKENS, DEFAULT_QUERIES, DEFAULT_WAYPOINTS, Head, HeadKind, HeadSpec,
    TextOutput,
};
use crate::kinds::{GeometryKind, Readout, TargetGeometry, readout};
use crate::reader::{self, Result, TableReader, string_array};
use crate::source::{Located, Location, most_derived};
use pvla_geometry::GraspOptions;
use pvla_interface::{CollisionSource, MAX_JSON_SAFE_SEED};

use crate::template::{self, BUILTIN_VARIABLES, QueryTemplate, is_identifier, offset_in_literal};

/// A validated pipeline.
#[derive(Debug, Clone)]
pub struct Pipeline {
    /// The file that was loaded (the last link of its `extends` chain).
    pub path: PathBuf,
    pub backbone: Backbone,
    pub heads: BTreeMap<String, Head>,
    pub contract: Contract,
    pub camera: CameraSetup,
    pub world: WorldConfig,
    pub executor: ExecutorConfig,
    pub transport: Transport,
    pub run: RunConfig,
    /// The grasp from perception's options: `[grasp]` over the defaults.
    pub grasp: GraspOptions,
    /// What the release puts over the PLACE point (`[grasp] release_over`).
    pub release_over: ReleaseOver,
}

/// What a pick-and-place release puts over the PLACE point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ReleaseOver {
    /// The pinch (the paper's PLACE: the tool goes to the point). Right for
    /// an object held at its middle (a block, a can).
    #[default]
    Pinch,
    /// The held object's footprint centre as perception measured it at the
    /// grasp (`pvla_geometry::GraspPose::footprint_centre`, sent to the
    /// executor as the grasp's `object_centre`): a bowl held by its rim
    /// lands centred on the plate, not a radius off.
    ObjectCentre,
}

impl ReleaseOver {
    pub fn as_str(self) -> &'static str {
        match self {
            ReleaseOver::Pinch => "pinch",
            ReleaseOver::ObjectCentre => "object_centre",
        }
    }
}

/// The numeric `[grasp]` keys, what differs between grippers, and the
/// [`GraspOptions`] field each sets.
type GraspField = fn(&mut GraspOptions) -> &mut f64;
const GRASP_NUMBERS: &[(&str, GraspField)] = &[
    ("max_opening_m", |o| &mut o.max_opening_m),
    ("opening_margin_m", |o| &mut o.opening_margin_m),
    ("compact_extent_m", |o| &mut o.compact_extent_m),
    ("pad_reach_m", |o| &mut o.pad_reach_m),
    ("max_grasp_depth_m", |o| &mut o.max_grasp_depth_m),
    ("grasp_height_fraction", |o| &mut o.grasp_height_fraction),
    ("local_radius_m", |o| &mut o.local_radius_m),
    ("max_object_height_m", |o| &mut o.max_object_height_m),
    ("support_radius_m", |o| &mut o.support_radius_m),
    ("hand_half_length_m", |o| &mut o.hand_half_length_m),
    ("hand_half_width_m", |o| &mut o.hand_half_width_m),
    ("hand_height_m", |o| &mut o.hand_height_m),
];

/// `[grasp]` over [`GraspOptions::default`], validated (a bad value is
/// reported at its key), and its `release_over`.
fn read_grasp(node: &Node) -> Result<(GraspOptions, ReleaseOver)> {
    let keys: Vec<&str> = GRASP_NUMBERS
        .iter()
        .map(|(key, _)| *key)
        .chain(["release_over"])
        .collect();
    let t = TableReader::new(node, "[grasp]", &keys)?;
    let release_over = match t.opt_string("release_over")? {
        None => ReleaseOver::default(),
        Some(v) => match v.value.as_str() {
            "pinch" => ReleaseOver::Pinch,
            "object_centre" => ReleaseOver::ObjectCentre,
            other => {
                return Err(PipelineDiagnostic::new(
                    v.at.clone(),
                    format!("unknown release_over `{other}` in [grasp]"),
                )
                .with_help(
                    "the release puts the `pinch` or the `object_centre` over the PLACE point",
                )
                .into());
            }
        },
    };
    let mut options = GraspOptions::default();
    for &(key, field) in GRASP_NUMBERS {
        let Some(value) = t.opt_float(key)? else {
            continue;
        };
        *field(&mut options) = value.value;
        if let Err(e) = options.validate() {
            return Err(ContractsError::at(&value.at, format!("[grasp] {e}")));
        }
    }
    Ok((options, release_over))
}

/// The vision-language backbone: a registered kind and the checkpoint
/// directory it loads from.
///
/// The kinds are not known here: backbones register themselves with
/// `pvla-grounding`'s registry (`pvla_grounding::readout`), and the runner
/// and `pvla check` resolve `kind` there, reporting an unknown one at this
/// key.
#[derive(Debug, Clone, PartialEq)]
pub struct Backbone {
    /// The registered backbone kind (`embedded`, `qwen2_5_vl`, ...).
    pub kind: Located<String>,
    /// The checkpoint directory, relative to the file that names it.
    pub checkpoint: Located<PathBuf>,
    /// Typed heads trained on this backbone while it stayed frozen (the
    /// directory `pvla train` writes with `heads.json`), for kinds whose
    /// checkpoint holds none.
    pub heads: Option<Located<PathBuf>>,
}

impl Backbone {
    pub fn kind(&self) -> &str {
        &self.kind.value
    }
}

/// The slot contract: which head feeds which execution slot.
#[derive(Debug, Clone, PartialEq)]
pub struct Contract {
    /// Slots in execution order (ascending `order`).
    pub slots: Vec<Slot>,
    /// Template variables the pipeline adds to the built-in ones.
    pub task_fields: Vec<String>,
}

/// One `[contract.slots.<name>]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Slot {
    pub name: String,
    pub head: String,
    /// What the slot's executor stage needs.
    pub consumes: GeometryKind,
    /// What the head emits, with its size.
    pub emits: TargetGeometry,
    /// How the slot reads the head's output.
    pub readout: Readout,
    pub template: QueryTemplate,
    /// Whether the template is the slot's default (no `template` key).
    pub default_template: bool,
    pub order: u32,
    /// How the slot's image point becomes its robot-frame target.
    pub lift: SlotLift,
    /// The `[contract.slots.<name>]` key.
    pub at: Location,
}

/// How a slot's image point is lifted to the robot frame (`lift`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum SlotLift {
    /// The point at its depth, through K and T_r<-c (the paper's equation).
    #[default]
    Point,
    /// As `Point`, then moved to the centre of the top face when it lies on
    /// a compact object (a block that fits between the jaws whichever way
    /// it is turned; `pvla_geometry::compact_top_centre`): a PLACE onto a
    /// block releases over the block's middle wherever on its top the head
    /// pointed. On anything else (a plate, a towel, the table) the point
    /// stays. Our extension of the paper, for stacking.
    CompactTop,
    /// As `Point`, then moved to the middle of the footprint of the object
    /// under it, at its top (`pvla_geometry::footprint_top_centre`): a PLACE
    /// into a basket or onto a plate releases over its middle wherever on
    /// it the head pointed (a basket's floor is mostly hidden behind its
    /// near wall, so its point is as often on a wall or the rim). The depth
    /// is read `radius_m` around the point (`lift_radius_m`; default the
    /// `[grasp]` `support_radius_m`), which must reach past the widest goal's
    /// far side. Where the point is on the support itself, or the object
    /// runs past that radius (a cabinet, a counter), the point stays. Our
    /// extension of the paper, for containers.
    FootprintCentre {
        /// How far around the point the depth is read, metres.
        radius_m: Option<f64>,
    },
}

impl SlotLift {
    pub fn as_str(self) -> &'static str {
        match self {
            SlotLift::Point => "point",
            SlotLift::CompactTop => "compact_top",
            SlotLift::FootprintCentre { .. } => "footprint_centre",
        }
    }
}

/// `[executor]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutorConfig {
    pub source: ComponentSource,
    /// The free `config` table, passed to the executor as JSON (`{}` when absent).
    pub config: serde_json::Value,
    /// Where the executor's collision world comes from (`collision`,
    /// default `"depth"`: built from the depth image, what a robot has).
    pub collision: CollisionSource,
    /// Executor calls per episode at most (`max_calls`, default 2000).
    pub max_calls: u32,
}

/// `[world]`: where observations come from and commands go. Absent: the
/// embedded WidowX simulator (`builtin = "widowx-sim"`).
#[derive(Debug, Clone, PartialEq)]
pub struct WorldConfig {
    pub source: ComponentSource,
    /// The free `config` table, passed to the world as JSON (`{}` when absent).
    pub config: serde_json::Value,
}

/// The world a pipeline without `[world]` runs against.
pub const DEFAULT_WORLD: &str = "widowx-sim";

/// Where an executor or a world comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum ComponentSource {
    /// A built-in executor linked into the binary, by registry name.
    Builtin { name: Located<String> },
    /// A shared library implementing the C ABI.
    Plugin {
        path: Located<PathBuf>,
        /// Expected SHA-256 of the library, lowercase hex.
        sha256: Option<Located<String>>,
    },
    /// An executor (world) served over the transport under
    /// `pvla/executor/<name>` (`pvla/world/<name>`).
    Remote {
        key: Located<String>,
        timeout_ms: u64,
    },
}

/// Prefix of a remote executor's key expression.
pub const REMOTE_EXECUTOR_PREFIX: &str = "pvla/executor/";
/// Prefix of a remote world's key expression.
pub const REMOTE_WORLD_PREFIX: &str = "pvla/world/";
/// Default of `[executor] max_calls`.
pub const DEFAULT_MAX_CALLS: u32 = 2000;
/// How long a remote call may take when `timeout_ms` is not given.
pub const DEFAULT_REMOTE_TIMEOUT_MS: u64 = 10_000;

/// `[transport]`.
#[derive(Debug, Clone, PartialEq)]
pub enum Transport {
    /// Everything in one process.
    Local,
    Zenoh {
        /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
        listen: Vec<String>,
        /// Endpoints to connect to.
        connect: Vec<String>,
        /// A Zenoh JSON5 configuration file, applied before `listen`/`connect`.
        config_file: Option<Located<PathBuf>>,
    },
    Lcm {
        /// LCM provider URL, e.g. `udpm://239.255.76.67:7667?ttl=0` or `memq://`.
        url: Located<String>,
    },
}

impl Transport {
    pub fn kind(&self) -> &'static str {
        match self {
            Transport::Local => "local",
            Transport::Zenoh { .. } => "zenoh",
            Transport::Lcm { .. } => "lcm",
        }
    }
}

/// `[run]`.
#[derive(Debug, Clone, PartialEq)]
pub struct RunConfig {
    /// Task keys; the world checks them. Empty when `suite` names them.
    pub tasks: Vec<Located<String>>,
    /// One of the world's suites (`WorldDescription::suites`): its tasks
    /// replace `tasks`.
    pub suite: Option<Located<String>>,
    /// Episodes per task.
    pub episodes: u32,
    /// Randomized layouts drawn from this seed; `None`: the executor's
    /// canonical layouts.
    pub seed: Option<u64>,
    pub output: Located<PathBuf>,
}

const TOP_LEVEL_KEYS: &[&str] = &[
    "backbone",
    "heads",
    "contract",
    "camera",
    "world",
    "executor",
    "transport",
    "run",
    "grasp",
];

impl Pipeline {
    /// Load `path` (and every file it extends) and validate it.
    pub fn load(path: impl AsRef<Path>) -> std::result::Result<Pipeline, ContractsError> {
        let path = path.as_ref();
        let root = document::load(path)?;
        Pipeline::from_document(path, &root)
    }

    fn from_document(path: &Path, root: &Node) -> Result<Pipeline> {
        let top = TableReader::new(root, "the pipeline", TOP_LEVEL_KEYS)?;
        let section = |key: &str| {
            top.get(key).ok_or_else(|| {
                ContractsError::from(
                    PipelineDiagnostic::new(
                        root.at.narrowed(0..0),
                        format!("missing [{key}] section"),
                    )
                    .with_label("in this pipeline")
                    .with_help(format!(
                        "a pipeline needs [{}] (its `extends` chain may provide them)",
                        ["backbone", "heads", "contract", "camera", "executor", "run"].join("], [")
                    )),
                )
            })
        };
        let backbone = read_backbone(section("backbone")?)?;
        let heads = read_heads(section("heads")?)?;
        let contract = read_contract(section("contract")?, &heads)?;
        let camera = camera::read(section("camera")?)?;
        let executor = read_executor(section("executor")?)?;
        let world = match top.get("world") {
            Some(node) => {
                let t = TableReader::new(node, "[world]", &COMPONENT_KEYS)?;
                let (source, config) = read_component(node, &t, "world", REMOTE_WORLD_PREFIX)?;
                WorldConfig { source, config }
            }
            None => WorldConfig {
                source: ComponentSource::Builtin {
                    name: Located::new(DEFAULT_WORLD.to_string(), root.at.narrowed(0..0)),
                },
                config: serde_json::Value::Object(Default::default()),
            },
        };
        let transport = match top.get("transport") {
            Some(node) => read_transport(node)?,
            None => Transport::Local,
        };
        for (what, source) in [("executor", &executor.source), ("world", &world.source)] {
            if let (ComponentSource::Remote { key, .. }, Transport::Local) = (source, &transport) {
                return Err(PipelineDiagnostic::new(
                    key.at.clone(),
                    format!(
                        "remote {what} `{}` needs a transport, but [transport] is local",
                        key.value
                    ),
                )
                .with_help("set [transport] kind = \"zenoh\" or \"lcm\"")
                .into());
            }
        }
        let run = read_run(section("run")?)?;
        let (grasp, release_over) = match top.get("grasp") {
            Some(node) => read_grasp(node)?,
            None => (GraspOptions::default(), ReleaseOver::default()),
        };
        Ok(Pipeline {
            path: path.to_path_buf(),
            backbone,
            heads,
            contract,
            camera,
            world,
            executor,
            transport,
            run,
            grasp,
            release_over,
        })
    }
}

fn read_kind(t: &TableReader<'_>, kinds: &[&str]) -> Result<Located<String>> {
    let kind = t.string("kind")?;
    if !kinds.contains(&kind.value.as_str()) {
        return Err(unknown_kind(&kind, &t.name, kinds));
    }
    Ok(kind)
}

fn unknown_kind(kind: &Located<String>, section: &str, kinds: &[&str]) -> ContractsError {
    PipelineDiagnostic::new(
        kind.at.clone(),
        format!("unknown kind `{}` in {section}", kind.value),
    )
    .with_label("unknown kind")
    .with_help(format!("known kinds: {}", kinds.join(", ")))
    .into()
}

/// Peek at `kind` so the table's allowed keys can depend on it.
fn kind_of(node: &Node) -> Option<&str> {
    match &node.value {
        Value::Table(t) => match t.entries.get("kind").map(|e| &e.node.value) {
            Some(Value::String(s)) => Some(s),
            _ => None,
        },
        _ => None,
    }
}

fn read_backbone(node: &Node) -> Result<Backbone> {
    let t = TableReader::new(node, "[backbone]", &["kind", "checkpoint", "heads"])?;
    Ok(Backbone {
        kind: t.string("kind")?,
        checkpoint: t.path("checkpoint")?,
        heads: t.opt_path("heads")?,
    })
}

fn head_kinds() -> Vec<&'static str> {
    HeadKind::ALL.iter().map(|k| k.as_str()).collect()
}

fn read_heads(node: &Node) -> Result<BTreeMap<String, Head>> {
    let Value::Table(table) = &node.value else {
        return Err(reader::type_error(node, "[heads] must be a table of heads"));
    };
    if table.entries.is_empty() {
        return Err(ContractsError::at(&node.at, "[heads] declares no head"));
    }
    let mut heads = BTreeMap::new();
    for (name, entry) in &table.entries {
        let (spec, kind_at) = read_head(&entry.node, name)?;
        heads.insert(
            name.clone(),
            Head {
                name: name.clone(),
                spec,
                at: entry.key_at.clone(),
                kind_at,
            },
        );
    }
    Ok(heads)
}

fn read_head(node: &Node, name: &str) -> Result<(HeadSpec, Location)> {
    let section = format!("[heads.{name}]");
    let allowed: &[&str] = match kind_of(node).and_then(HeadKind::from_name) {
        Some(HeadKind::Pointing) => &["kind", "queries", "lora"],
        Some(HeadKind::Ofg) => &["kind", "queries", "lora", "heatmap"],
        Some(HeadKind::Vtg) => &["kind", "waypoints", "lora"],
        Some(HeadKind::Attention) => &["kind", "lora"],
        Some(HeadKind::Text) => &["kind", "output", "waypoints", "max_new_tokens", "lora"],
        None => &[
            "kind",
            "queries",
            "lora",
            "heatmap",
            "waypoints",
            "output",
            "max_new_tokens",
        ],
    };
    let t = TableReader::new(node, section, allowed)?;
    let kind_name = t.string("kind")?;
    let Some(kind) = HeadKind::from_name(&kind_name.value) else {
        return Err(unknown_kind(&kind_name, &t.name, &head_kinds()));
    };
    let lora = t.opt_string("lora")?.map(|l| l.value);
    let positive = |key: &str, default: u32| -> Result<u32> {
        match t.opt_u32(key)? {
            Some(v) if v.value == 0 => Err(ContractsError::at(
                &v.at,
                format!("{} must be at least 1", t.field(key)),
            )),
            Some(v) => Ok(v.value),
            None => Ok(default),
        }
    };
    let spec = match kind {
        HeadKind::Pointing => HeadSpec::Pointing {
            queries: positive("queries", DEFAULT_QUERIES)?,
            lora,
        },
        HeadKind::Ofg => {
            let heatmap = t.required("heatmap")?;
            let field = t.field("heatmap");
            let (items, at) = reader::as_array(heatmap, &field)?;
            let dims: Vec<u32> = items
                .iter()
                .map(|i| reader::as_u32(i, &format!("each element of {field}")).map(|v| v.value))
                .collect::<Result<_>>()?;
            let [height, width] = dims[..] else {
                return Err(ContractsError::at(
                    at,
                    format!(
                        "{field} must be [height, width], got {} numbers",
                        dims.len()
                    ),
                ));
            };
            if height < 2 || width < 2 {
                return Err(ContractsError::at(
                    at,
                    format!(
                        "{field} must be at least [2, 2] (the peak maps through H_o - 1 and W_o - 1), got [{height}, {width}]"
                    ),
                ));
            }
            HeadSpec::Ofg {
                queries: positive("queries", DEFAULT_QUERIES)?,
                lora,
                heatmap_height: height,
                heatmap_width: width,
            }
        }
        HeadKind::Vtg => HeadSpec::Vtg {
            waypoints: positive("waypoints", DEFAULT_WAYPOINTS)?,
            lora,
        },
        HeadKind::Attention => HeadSpec::Attention { lora },
        HeadKind::Text => {
            let output = t.string("output")?;
            let output = match output.value.as_str() {
                "point" => {
                    if let Some(at) = t.key_at("waypoints") {
                        return Err(ContractsError::at(
                            at,
                            format!(
                                "`waypoints` in {} applies only to output = \"trajectory\"",
                                t.name
                            ),
                        ));
                    }
                    TextOutput::Point
                }
                "trajectory" => TextOutput::Trajectory {
                    waypoints: positive("waypoints", DEFAULT_WAYPOINTS)?,
                },
                other => {
                    return Err(PipelineDiagnostic::new(
                        output.at.clone(),
                        format!("unknown text output `{other}` in {}", t.name),
                    )
                    .with_help("a text head's output is \"point\" or \"trajectory\"")
                    .into());
                }
            };
            HeadSpec::Text {
                output,
                max_new_tokens: positive("max_new_tokens", DEFAULT_MAX_NEW_TOKENS)?,
                lora,
            }
        }
    };
    Ok((spec, kind_name.at))
}

fn read_contract(node: &Node, heads: &BTreeMap<String, Head>) -> Result<Contract> {
    let t = TableReader::new(node, "[contract]", &["slots", "task_fields"])?;
    let mut task_fields = Vec::new();
    if let Some((items, _)) = t.opt_array("task_fields")? {
        for field in string_array(items, &t.field("task_fields"))? {
            let name = field.value.as_str();
            let problem = if BUILTIN_VARIABLES.contains(&name) {
                Some(format!("`{name}` is a built-in template variable"))
            } else if task_fields.contains(&field.value) {
                Some(format!("task field `{name}` is declared twice"))
            } else if !is_identifier(name) {
                Some(format!(
                    "task field `{name}` is not a name (letters, digits and `_`, not starting with a digit)"
                ))
            } else {
                None
            };
            if let Some(problem) = problem {
                return Err(ContractsError::at(&field.at, problem));
            }
            task_fields.push(field.value);
        }
    }
    let known: Vec<&str> = BUILTIN_VARIABLES
        .iter()
        .copied()
        .chain(task_fields.iter().map(String::as_str))
        .collect();

    let slots_node = t.required("slots")?;
    let Value::Table(slots_table) = &slots_node.value else {
        return Err(reader::type_error(
            slots_node,
            "`slots` in [contract] must be a table of slots",
        ));
    };
    if slots_table.entries.is_empty() {
        return Err(ContractsError::at(
            &slots_node.at,
            "[contract.slots] declares no slot",
        ));
    }
    let mut slots: Vec<Slot> = Vec::new();
    let mut orders: BTreeMap<u32, (String, Location)> = BTreeMap::new();
    for (name, entry) in &slots_table.entries {
        let slot = read_slot(name, entry, heads, &known)?;
        let order_at = match &entry.node.value {
            Value::Table(t) => t.entries.get("order").map(|e| e.node.at.clone()),
            _ => None,
        }
        .unwrap_or_else(|| entry.key_at.clone());
        if let Some((other, _)) = orders.get(&slot.order) {
            return Err(PipelineDiagnostic::new(
                order_at,
                format!(
                    "slots `{other}` and `{name}` both have order {}",
                    slot.order
                ),
            )
            .with_label("duplicate order")
            .with_help("each slot needs its own `order`: it is the execution order")
            .into());
        }
        orders.insert(slot.order, (name.clone(), order_at));
        slots.push(slot);
    }
    slots.sort_by_key(|s| s.order);
    Ok(Contract { slots, task_fields })
}

fn read_slot(
    name: &str,
    entry: &document::Entry,
    heads: &BTreeMap<String, Head>,
    known: &[&str],
) -> Result<Slot> {
    let section = format!("[contract.slots.{name}]");
    let t = TableReader::new(
        &entry.node,
        section,
        &[
            "head",
            "consumes",
            "order",
            "template",
            "lift",
            "lift_radius_m",
        ],
    )?;
    let head_name = t.string("head")?;
    let Some(head) = heads.get(&head_name.value) else {
        return Err(PipelineDiagnostic::new(
            head_name.at.clone(),
            format!(
                "slot `{name}` names head `{}`, which is not declared",
                head_name.value
            ),
        )
        .with_label("unknown head")
        .with_help(format!(
            "declared heads: {}",
            heads.keys().cloned().collect::<Vec<_>>().join(", ")
        ))
        .into());
    };
    let consumes_value = t.string("consumes")?;
    let consumes = match consumes_value.value.as_str() {
        "point" => GeometryKind::Point,
        "heatmap" => GeometryKind::Heatmap,
        "trajectory" => GeometryKind::Trajectory,
        other => {
            return Err(PipelineDiagnostic::new(
                consumes_value.at.clone(),
                format!("unknown geometry kind `{other}` in {}", t.name),
            )
            .with_help("a slot consumes a point, a heatmap or a trajectory")
            .into());
        }
    };
    let emits = head.spec.emits();
    let Some(readout) = readout(consumes, emits.kind()) else {
        let mismatch = ContractsError::KindMismatch {
            slot: name.to_string(),
            head: head_name.value.clone(),
            consumed: consumes,
            emitted: emits.kind(),
        };
        // Report where the user last touched one of the three values involved.
        let at = most_derived(&[&head_name.at, &consumes_value.at, &head.kind_at]);
        return Err(PipelineDiagnostic::new(at.clone(), mismatch.to_string())
            .with_label(format!(
                "head `{}` ({}) emits a {}; slot `{name}` consumes a {consumes}",
                head_name.value,
                head.spec.kind(),
                emits.kind()
            ))
            .into());
    };
    let order = t.u32("order")?.value;
    let lift = match t.opt_string("lift")? {
        None => SlotLift::Point,
        Some(v) => match v.value.as_str() {
            "point" => SlotLift::Point,
            "compact_top" => SlotLift::CompactTop,
            "footprint_centre" => SlotLift::FootprintCentre { radius_m: None },
            other => {
                return Err(PipelineDiagnostic::new(
                    v.at.clone(),
                    format!("unknown lift `{other}` in {}", t.name),
                )
                .with_help(
                    "a slot lifts its `point`, its point onto a `compact_top`, or onto the \
                     `footprint_centre` of what it is on",
                )
                .into());
            }
        },
    };
    let lift = match (t.opt_float("lift_radius_m")?, lift) {
        (None, lift) => lift,
        (Some(r), SlotLift::FootprintCentre { .. }) => {
            if !(r.value.is_finite() && r.value > 0.0) {
                return Err(PipelineDiagnostic::new(
                    r.at.clone(),
                    format!(
                        "lift_radius_m = {} in {} is not a positive length",
                        r.value, t.name
                    ),
                )
                .with_help("metres around the point in which the goal's footprint is looked for")
                .into());
            }
            SlotLift::FootprintCentre {
                radius_m: Some(r.value),
            }
        }
        (Some(r), lift) => {
            return Err(PipelineDiagnostic::new(
                r.at.clone(),
                format!(
                    "lift_radius_m in {} is read only with lift = \"footprint_centre\", not `{}`",
                    t.name,
                    lift.as_str()
                ),
            )
            .into());
        }
    };
    let (template, default_template) = match t.opt_string("template")? {
        Some(text) => (parse_template_at(&text, known)?, false),
        None => match template::default_template(name) {
            Some(text) => (QueryTemplate::parse(text, known)?, true),
            None => {
                return Err(PipelineDiagnostic::new(
                    entry.key_at.clone(),
                    format!("missing key `template` in [contract.slots.{name}]"),
                )
                .with_help("only the slots `pick` and `place` have default templates")
                .into());
            }
        },
    };
    Ok(Slot {
        name: name.to_string(),
        head: head_name.value,
        consumes,
        emits,
        readout,
        template,
        default_template,
        order,
        lift,
        at: entry.key_at.clone(),
    })
}

/// Parse a template written in a file, reporting errors at their span
/// inside the string literal.
fn parse_template_at(text: &Located<String>, known: &[&str]) -> Result<QueryTemplate> {
    QueryTemplate::parse_spanned(&text.value, known).map_err(|e| {
        let raw = text.at.raw();
        let at = match (
            offset_in_literal(raw, e.span.start),
            offset_in_literal(raw, e.span.end),
        ) {
            (Some(start), Some(end)) => text.at.narrowed(start..end.max(start + 1)),
            _ => text.at.clone(),
        };
        PipelineDiagnostic::new(at, format!("invalid query template: {}", e.message))
            .with_label("here")
            .into()
    })
}

/// Keys of `[world]`; `[{what}]` adds `collision` and `max_calls`.
const COMPONENT_KEYS: [&str; 6] = [
    "builtin",
    "plugin",
    "sha256",
    "remote",
    "timeout_ms",
    "config",
];

fn read_executor(node: &Node) -> Result<ExecutorConfig> {
    let mut keys = COMPONENT_KEYS.to_vec();
    keys.extend(["collision", "max_calls"]);
    let t = TableReader::new(node, "[{what}]", &keys)?;
    let (source, config) = read_component(node, &t, "executor", REMOTE_EXECUTOR_PREFIX)?;
    let collision = match t.opt_string("collision")? {
        None => CollisionSource::Depth,
        Some(c) => match c.value.as_str() {
            "depth" => CollisionSource::Depth,
            "simulator" => CollisionSource::Simulator,
            "none" => CollisionSource::None,
            other => {
                return Err(ContractsError::at(
                    &c.at,
                    format!(
                        "`collision` in [executor] must be \"depth\", \"simulator\" or \"none\", got `{other}`"
                    ),
                ));
            }
        },
    };
    let max_calls = match t.get("max_calls") {
        Some(n) => {
            let v = reader::as_integer(n, &t.field("max_calls"))?;
            u32::try_from(v.value)
                .ok()
                .filter(|&c| c > 0)
                .ok_or_else(|| {
                    ContractsError::at(
                        &v.at,
                        format!(
                            "`max_calls` in [executor] must be a positive integer, got {}",
                            v.value
                        ),
                    )
                })?
        }
        None => DEFAULT_MAX_CALLS,
    };
    Ok(ExecutorConfig {
        source,
        config,
        collision,
        max_calls,
    })
}

/// The source and config of `[{what}]` or `[world]` (`what`).
fn read_component(
    node: &Node,
    t: &TableReader,
    what: &str,
    prefix: &str,
) -> Result<(ComponentSource, serde_json::Value)> {
    let given: Vec<&str> = ["builtin", "plugin", "remote"]
        .into_iter()
        .filter(|k| t.has(k))
        .collect();
    let source = match given[..] {
        ["builtin"] => {
            let name = t.string("builtin")?;
            if name.value.trim().is_empty() {
                return Err(ContractsError::at(
                    &name.at,
                    format!("`builtin` in [{what}] must not be empty"),
                ));
            }
            ComponentSource::Builtin { name }
        }
        ["plugin"] => {
            let sha256 = t.opt_string("sha256")?;
            if let Some(sha) = &sha256
                && !(sha.value.len() == 64 && sha.value.bytes().all(|b| b.is_ascii_hexdigit()))
            {
                return Err(ContractsError::at(
                    &sha.at,
                    format!(
                        "`sha256` in [{what}] must be 64 hexadecimal digits, got `{}`",
                        sha.value
                    ),
                ));
            }
            ComponentSource::Plugin {
                path: t.path("plugin")?,
                sha256: sha256.map(|s| Located::new(s.value.to_ascii_lowercase(), s.at)),
            }
        }
        ["remote"] => {
            let key = t.string("remote")?;
            let name = key.value.strip_prefix(prefix).unwrap_or("");
            if name.is_empty() || name.contains(['*', '$', '?', '#', '/']) {
                return Err(PipelineDiagnostic::new(
                    key.at.clone(),
                    format!(
                        "`remote` in [{what}] must be `{prefix}<name>` with a plain name, got `{}`",
                        key.value
                    ),
                )
                .into());
            }
            let timeout_ms = match t.get("timeout_ms") {
                Some(n) => {
                    let v = reader::as_integer(n, &t.field("timeout_ms"))?;
                    u64::try_from(v.value)
                        .ok()
                        .filter(|&ms| ms > 0)
                        .ok_or_else(|| {
                            ContractsError::at(
                                &v.at,
                                format!(
                                    "`timeout_ms` in [{what}] must be positive, got {}",
                                    v.value
                                ),
                            )
                        })?
                }
                None => DEFAULT_REMOTE_TIMEOUT_MS,
            };
            ComponentSource::Remote { key, timeout_ms }
        }
        [] => {
            return Err(PipelineDiagnostic::new(
                node.at.clone(),
                format!("[{what}] names no {what}"),
            )
            .with_help(format!("give one of `builtin = \"name\"`, `plugin = \"path\"` or `remote = \"{prefix}<name>\"`"))
            .into());
        }
        _ => {
            let second = t.key_at(given[1]).unwrap_or(&node.at);
            return Err(ContractsError::at(
                second,
                format!(
                    "[{what}] gives both `{}` and `{}`: give exactly one",
                    given[0], given[1]
                ),
            ));
        }
    };
    // Settings of one source are errors on another, rather than ignored.
    for (key, belongs) in [("sha256", "plugin"), ("timeout_ms", "remote")] {
        if let Some(at) = t.key_at(key)
            && !t.has(belongs)
        {
            return Err(ContractsError::at(
                at,
                format!("`{key}` in [{what}] applies only to a `{belongs}` {what}"),
            ));
        }
    }
    let config = match t.get("config") {
        Some(
            n @ Node {
                value: Value::Table(_),
                ..
            },
        ) => to_json(n)?,
        Some(n) => {
            return Err(reader::type_error(
                n,
                &format!("`config` in [{what}] must be a table"),
            ));
        }
        None => serde_json::Value::Object(Default::default()),
    };
    Ok((source, config))
}

/// A TOML value as JSON, for the executor's free `config` table.
fn to_json(node: &Node) -> Result<serde_json::Value> {
    Ok(match &node.value {
        Value::String(s) | Value::Datetime(s) => serde_json::Value::String(s.clone()),
        Value::Integer(i) => serde_json::Value::from(*i),
        Value::Float(f) => serde_json::Number::from_f64(*f)
            .map(serde_json::Value::Number)
            .ok_or_else(|| {
                ContractsError::at(
                    &node.at,
                    format!("{f} cannot be passed to an executor: JSON has no NaN or infinity"),
                )
            })?,
        Value::Boolean(b) => serde_json::Value::Bool(*b),
        Value::Array(items) => {
            serde_json::Value::Array(items.iter().map(to_json).collect::<Result<_>>()?)
        }
        Value::Table(t) => serde_json::Value::Object(
            t.entries
                .iter()
                .map(|(k, e)| Ok((k.clone(), to_json(&e.node)?)))
                .collect::<Result<_>>()?,
        ),
    })
}

fn read_transport(node: &Node) -> Result<Transport> {
    let t = TableReader::new(node, "[transport]", &["kind", "zenoh", "lcm"])?;
    let kind = read_kind(&t, &["local", "zenoh", "lcm"])?;
    for section in ["zenoh", "lcm"] {
        if let Some(at) = t.key_at(section)
            && kind.value != section
        {
            return Err(ContractsError::at(
                at,
                format!(
                    "[transport.{section}] is given, but [transport] kind = \"{}\"",
                    kind.value
                ),
            ));
        }
    }
    Ok(match kind.value.as_str() {
        "zenoh" => {
            let Some(zenoh) = t.get("zenoh") else {
                return Err(t.missing("zenoh"));
            };
            let z = TableReader::new(
                zenoh,
                "[transport.zenoh]",
                &["listen", "connect", "config_file"],
            )?;
            let endpoints = |key: &str| -> Result<Vec<String>> {
                let Some((items, _)) = z.opt_array(key)? else {
                    return Ok(Vec::new());
                };
                string_array(items, &z.field(key))?
                    .into_iter()
                    .map(|e| check_endpoint(e, &z.field(key)))
                    .collect()
            };
            let listen = endpoints("listen")?;
            let connect = endpoints("connect")?;
            let config_file = z.opt_path("config_file")?;
            if listen.is_empty() && connect.is_empty() && config_file.is_none() {
                return Err(ContractsError::at(
                    &zenoh.at.narrowed(0..0),
                    "[transport.zenoh] gives no `listen`, `connect` or `config_file`: a session with multicast scouting off would reach nobody",
                ));
            }
            Transport::Zenoh {
                listen,
                connect,
                config_file,
            }
        }
        "lcm" => {
            let Some(lcm) = t.get("lcm") else {
                return Err(t.missing("lcm"));
            };
            let l = TableReader::new(lcm, "[transport.lcm]", &["url"])?;
            let url = l.string("url")?;
            let scheme = url.value.split_once("://").map(|(s, _)| s);
            if !matches!(scheme, Some("udpm" | "memq" | "file" | "tcpq")) {
                return Err(PipelineDiagnostic::new(
                    url.at.clone(),
                    format!(
                        "`url` in [transport.lcm] is not an LCM provider URL: `{}`",
                        url.value
                    ),
                )
                .with_help("LCM URLs look like `udpm://239.255.76.67:7667?ttl=0` or `memq://`")
                .into());
            }
            Transport::Lcm { url }
        }
        _ => Transport::Local,
    })
}

/// A Zenoh endpoint is `<protocol>/<address>`, e.g. `tcp/127.0.0.1:7447`.
fn check_endpoint(endpoint: Located<String>, field: &str) -> Result<String> {
    match endpoint.value.split_once('/') {
        Some((protocol, address))
            if !protocol.is_empty()
                && !address.is_empty()
                && protocol.bytes().all(|b| b.is_ascii_alphanumeric()) =>
        {
            Ok(endpoint.value)
        }
        _ => Err(PipelineDiagnostic::new(
            endpoint.at.clone(),
            format!("{field}: `{}` is not a Zenoh endpoint", endpoint.value),
        )
        .with_help("endpoints are `<protocol>/<address>`, e.g. `tcp/127.0.0.1:7447`")
        .into()),
    }
}

fn read_run(node: &Node) -> Result<RunConfig> {
    let t = TableReader::new(
        node,
        "[run]",
        &["tasks", "suite", "episodes", "seed", "output"],
    )?;
    let suite = t.opt_string("suite")?;
    if let Some(name) = &suite
        && name.value.trim().is_empty()
    {
        return Err(ContractsError::at(&name.at, "`suite` in [run] is empty"));
    }
    let tasks = if suite.is_some() && !t.has("tasks") {
        Vec::new()
    } else {
        let (items, tasks_at) = t.array("tasks")?;
        let tasks = string_array(items, &t.field("tasks"))?;
        if tasks.is_empty() {
            return Err(ContractsError::at(tasks_at, "`tasks` in [run] is empty"));
        }
        tasks
    };
    for (i, task) in tasks.iter().enumerate() {
        if task.value.trim().is_empty() {
            return Err(ContractsError::at(&task.at, "a task key must not be empty"));
        }
        if tasks[..i].iter().any(|t| t.value == task.value) {
            return Err(ContractsError::at(
                &task.at,
                format!("task `{}` is listed twice in [run]", task.value),
            ));
        }
    }
    let episodes = t.u32("episodes")?;
    if episodes.value == 0 {
        return Err(ContractsError::at(
            &episodes.at,
            "`episodes` in [run] must be at least 1",
        ));
    }
    let seed = if t.has("seed") {
        let seed = t.integer("seed")?;
        match u64::try_from(seed.value) {
            Ok(s) if s <= MAX_JSON_SAFE_SEED => Some(s),
            _ => {
                return Err(ContractsError::at(
                    &seed.at,
                    format!(
                        "`seed` in [run] must be in 0..={MAX_JSON_SAFE_SEED} (2^53 - 1, exact \
                         in JSON readers that parse numbers as doubles), got {}",
                        seed.value
                    ),
                ));
            }
        }
    } else {
        None
    };
    Ok(RunConfig {
        tasks,
        suite,
        episodes: episodes.value,
        seed,
        output: t.path("output")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use pvla_geometry::DepthLookup;

    const BASE: &str = r#"
[backbone]
kind = "embedded"
checkpoint = "w/model"

[heads.pick]
kind = "ofg"
heatmap = [32, 48]

[heads.place]
kind = "pointing"

[contract.slots.place]
head = "place"
consumes = "point"
order = 1

[contract.slots.pick]
head = "pick"
consumes = "point"
order = 0

[camera]
preset = "simpler_env_3rd_view"

[camera.depth]
policy = "window"
k = 5

[executor]
builtin = "motion-planner"

[run]
tasks = ["spoon_on_towel"]
episodes = 2
seed = 3
output = "runs/test"
"#;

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
        let (message, at) =
            error_of("[grasp]\nmax_opening_m = 0.08\ngrasp_height_fraction = 1.5\n");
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
        assert_eq!(p.transport, Transport::Local);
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
            message.contains("unknown lift `centroid`")
                && message.contains("[contract.slots.place]"),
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
        let p =
            load_with("[contract.slots.place]\nlift = \"footprint_centre\"\nlift_radius_m = 0.2\n")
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
        assert_eq!(message, "slots `pick` and `place` both have order 0");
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
        let (message, at) =
            error_of("[contract.slots.pick]\ntemplate = \"the {color} {source}\"\n");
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
            matches!(&p.transport, Transport::Zenoh { listen, .. } if listen == &["tcp/127.0.0.1:7447"])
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
        let (message, _) = error_of(
            "[transport]\nkind = \"lcm\"\n[transport.lcm]\nurl = \"239.255.76.67:7667\"\n",
        );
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
}
