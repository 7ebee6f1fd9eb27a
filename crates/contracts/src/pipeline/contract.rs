//! `[contract]` and `[contract.slots.<name>]`: which head feeds which
//! execution slot, with its query template and how its point is lifted.

use std::collections::BTreeMap;

use crate::document::{self, Node, Value};
use crate::error::{ContractsError, PipelineDiagnostic};
use crate::heads::Head;
use crate::kinds::{GeometryKind, Readout, TargetGeometry, readout};
use crate::reader::{self, Result, TableReader, string_array};
use crate::source::{Located, Location, most_derived};
use crate::template::{self, BUILTIN_VARIABLES, QueryTemplate, is_identifier, offset_in_literal};

pub(super) const TABLE: &str = "[contract]";
pub(super) const KEYS: &[&str] = &["slots", "task_fields"];
/// How the page and the schema name a slot's table.
pub(super) const SLOT_TABLE: &str = "[contract.slots.<name>]";
pub(super) const SLOT_KEYS: &[&str] = &[
    "head",
    "consumes",
    "order",
    "template",
    "lift",
    "lift_radius_m",
];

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

pub(super) fn read(node: &Node, heads: &BTreeMap<String, Head>) -> Result<Contract> {
    let t = TableReader::new(node, TABLE, KEYS)?;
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
                return Err(ContractsError::at(
                    &field.at,
                    format!("{}: {problem}", t.field("task_fields")),
                ));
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
                    "slots `{other}` and `{name}` both have order {} in [contract.slots]",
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
    let t = TableReader::new(&entry.node, section, SLOT_KEYS)?;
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
        Some(text) => (
            parse_template_at(&text, &t.field("template"), known)?,
            false,
        ),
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
fn parse_template_at(text: &Located<String>, field: &str, known: &[&str]) -> Result<QueryTemplate> {
    QueryTemplate::parse_spanned(&text.value, known).map_err(|e| {
        let raw = text.at.raw();
        let at = match (
            offset_in_literal(raw, e.span.start),
            offset_in_literal(raw, e.span.end),
        ) {
            (Some(start), Some(end)) => text.at.narrowed(start..end.max(start + 1)),
            _ => text.at.clone(),
        };
        PipelineDiagnostic::new(
            at,
            format!("invalid query template, {field}: {}", e.message),
        )
        .with_label("here")
        .into()
    })
}
