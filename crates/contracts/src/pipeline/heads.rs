//! `[heads.<name>]`: the typed heads a pipeline declares, each a kind
//! (`crate::heads`) and its settings.

use std::collections::BTreeMap;

use super::{kind_of, unknown_kind};
use crate::document::{Node, Value};
use crate::error::{ContractsError, PipelineDiagnostic};
use crate::heads::{
    DEFAULT_MAX_NEW_TOKENS, DEFAULT_QUERIES, DEFAULT_WAYPOINTS, Head, HeadKind, HeadSpec,
    TextOutput,
};
use crate::reader::{self, Result, TableReader};
use crate::source::Location;

/// How the page and the schema name a head's table.
pub(super) const TABLE: &str = "[heads.<name>]";

/// The keys a head of `kind` takes; of every kind while the kind is
/// missing or unknown (that error comes next, at `kind`).
pub(super) fn keys(kind: Option<HeadKind>) -> &'static [&'static str] {
    match kind {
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
    }
}

fn head_kinds() -> Vec<&'static str> {
    HeadKind::ALL.iter().map(|k| k.as_str()).collect()
}

pub(super) fn read(node: &Node) -> Result<BTreeMap<String, Head>> {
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
    let allowed = keys(kind_of(node).and_then(HeadKind::from_name));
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
