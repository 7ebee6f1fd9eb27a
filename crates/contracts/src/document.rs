//! Pipeline files as located TOML trees, and their composition by `extends`.
//!
//! A file is parsed with the `toml` crate's span-keeping parser and turned
//! into a [`Node`] tree in which every value and key carries the
//! [`Location`] it was written at. `extends = "base.toml"` (relative to the
//! file that says it) loads the parent first and deep-merges the child over
//! it: tables merge key by key, every other value (arrays included) is
//! replaced whole. One exception keeps variants sound: when parent and
//! child tables choose different variants (see [`variant`]: a head turned
//! from `ofg` into `attention`, an executor from `builtin` into `remote`, a
//! camera from a preset into explicit intrinsics), the child's table replaces
//! the parent's, because the parent's settings belong to the other variant
//! and merging them would mix two variants in one table. Since every node keeps its own location, an error found after
//! the merge still points into the file of the chain that wrote the value.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use toml::de::{DeTable, DeValue};

use crate::error::{ContractsError, PipelineDiagnostic};
use crate::source::{Location, SourceFile, normalize};

/// One TOML value with where it was written.
#[derive(Debug, Clone)]
pub(crate) struct Node {
    pub value: Value,
    pub at: Location,
}

#[derive(Debug, Clone)]
pub(crate) enum Value {
    String(String),
    Integer(i64),
    Float(f64),
    Boolean(bool),
    /// A TOML date-time, kept as written.
    Datetime(String),
    Array(Vec<Node>),
    Table(Table),
}

/// A table's entries by key, each with the location of its key.
#[derive(Debug, Clone, Default)]
pub(crate) struct Table {
    pub entries: BTreeMap<String, Entry>,
}

#[derive(Debug, Clone)]
pub(crate) struct Entry {
    pub key_at: Location,
    pub node: Node,
}

impl Value {
    /// The TOML type name, for "expected X, found Y" messages.
    pub fn type_name(&self) -> &'static str {
        match self {
            Value::String(_) => "a string",
            Value::Integer(_) => "an integer",
            Value::Float(_) => "a float",
            Value::Boolean(_) => "a boolean",
            Value::Datetime(_) => "a date-time",
            Value::Array(_) => "an array",
            Value::Table(_) => "a table",
        }
    }
}

/// Parse one file's text into a located tree.
pub(crate) fn parse(file: &Arc<SourceFile>) -> Result<Node, ContractsError> {
    let text = file.text();
    let document = DeTable::parse(text).map_err(|error| {
        let span = error.span().unwrap_or(0..0);
        let at = Location::new(file.clone(), span);
        if error.message() == "duplicate key" {
            return PipelineDiagnostic::new(
                at.clone(),
                format!("TOML syntax error: duplicate key `{}`", at.raw()),
            )
            .with_label("defined before in this file")
            .with_help("a key or table is defined once per file; a file that `extends` another may override it");
        }
        PipelineDiagnostic::new(at, format!("TOML syntax error: {}", error.message()))
            .with_label("here")
    })?;
    let root_at = Location::new(file.clone(), 0..text.len());
    let table = convert_table(file, document.get_ref())?;
    Ok(Node {
        value: Value::Table(table),
        at: root_at,
    })
}

fn convert_table(file: &Arc<SourceFile>, table: &DeTable<'_>) -> Result<Table, ContractsError> {
    let mut entries = BTreeMap::new();
    for (key, value) in table.iter() {
        let key_at = Location::new(file.clone(), key.span());
        let node = convert_value(file, value.get_ref(), value.span())?;
        entries.insert(key.get_ref().to_string(), Entry { key_at, node });
    }
    Ok(Table { entries })
}

fn convert_value(
    file: &Arc<SourceFile>,
    value: &DeValue<'_>,
    span: std::ops::Range<usize>,
) -> Result<Node, ContractsError> {
    let at = Location::new(file.clone(), span);
    let value = match value {
        DeValue::String(s) => Value::String(s.to_string()),
        DeValue::Integer(i) => match i64::from_str_radix(i.as_str(), i.radix()) {
            Ok(v) => Value::Integer(v),
            Err(_) => {
                return Err(ContractsError::at(
                    &at,
                    format!("integer `{}` does not fit in 64 bits", at.raw()),
                ));
            }
        },
        DeValue::Float(f) => match f.as_str().replace('_', "").parse::<f64>() {
            Ok(v) => Value::Float(v),
            Err(_) => {
                return Err(ContractsError::at(
                    &at,
                    format!("`{}` is not a number", at.raw()),
                ));
            }
        },
        DeValue::Boolean(b) => Value::Boolean(*b),
        DeValue::Datetime(d) => Value::Datetime(d.to_string()),
        DeValue::Array(items) => Value::Array(
            items
                .iter()
                .map(|item| convert_value(file, item.get_ref(), item.span()))
                .collect::<Result<_, _>>()?,
        ),
        DeValue::Table(table) => Value::Table(convert_table(file, table)?),
    };
    Ok(Node { value, at })
}

/// Overlay `child` on `parent` (see the module docs for the rules).
pub(crate) fn merge(parent: Node, child: Node) -> Node {
    match (parent.value, child.value) {
        (Value::Table(mut base), Value::Table(over)) if !variant_changes(&base, &over) => {
            for (key, entry) in over.entries {
                let merged = match base.entries.remove(&key) {
                    Some(old) => Entry {
                        key_at: entry.key_at,
                        node: merge(old.node, entry.node),
                    },
                    None => entry,
                };
                base.entries.insert(key, merged);
            }
            Node {
                value: Value::Table(base),
                at: child.at,
            }
        }
        (_, value) => Node {
            value,
            at: child.at,
        },
    }
}

/// The variant a table chooses, if it is a table with variants: its `kind`
/// (backbone, heads, transport), which executor source it sets (`builtin`,
/// `plugin`, `remote`), or whether a camera is a `preset` or explicit.
fn variant(table: &Table) -> Option<String> {
    let has = |k: &str| table.entries.contains_key(k);
    if let Some(Value::String(kind)) = table.entries.get("kind").map(|e| &e.node.value) {
        return Some(format!("kind {kind}"));
    }
    if let Some(key) = ["builtin", "plugin", "remote", "preset"]
        .into_iter()
        .find(|k| has(k))
    {
        return Some(key.to_string());
    }
    [
        "width",
        "height",
        "fx",
        "fy",
        "cx",
        "cy",
        "robot_from_camera",
    ]
    .into_iter()
    .any(has)
    .then(|| "explicit camera".to_string())
}

/// Whether both tables choose a variant and the variants differ.
fn variant_changes(parent: &Table, child: &Table) -> bool {
    matches!((variant(parent), variant(child)), (Some(a), Some(b)) if a != b)
}

/// Load `path` and every file it `extends`, merged into one tree.
pub(crate) fn load(path: &Path) -> Result<Node, ContractsError> {
    let text = std::fs::read_to_string(path).map_err(|source| ContractsError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let mut chain = Vec::new();
    load_file(SourceFile::new(path.to_path_buf(), text), &mut chain)
}

/// One link of an `extends` chain: the file's canonical path (for cycle
/// detection) and the path as displayed.
struct Link {
    canonical: PathBuf,
    shown: PathBuf,
}

fn load_file(file: Arc<SourceFile>, chain: &mut Vec<Link>) -> Result<Node, ContractsError> {
    let canonical = std::fs::canonicalize(file.path()).unwrap_or_else(|_| file.path().into());
    chain.push(Link {
        canonical,
        shown: file.path().to_path_buf(),
    });
    let mut node = parse(&file)?;
    let extends = match &mut node.value {
        Value::Table(table) => table.entries.remove("extends"),
        _ => None,
    };
    let Some(extends) = extends else {
        return Ok(node);
    };
    let at = extends.node.at.clone();
    let Value::String(parent_path) = &extends.node.value else {
        return Err(PipelineDiagnostic::new(
            at,
            format!(
                "`extends` must be a string (a path to the base pipeline), found {}",
                extends.node.value.type_name()
            ),
        )
        .into());
    };
    let parent_shown = normalize(
        &file
            .path()
            .parent()
            .unwrap_or(Path::new(""))
            .join(parent_path),
    );
    let parent_text = std::fs::read_to_string(&parent_shown).map_err(|error| {
        PipelineDiagnostic::new(
            at.clone(),
            format!(
                "cannot read `{}`, the base this file extends: {error}",
                parent_shown.display()
            ),
        )
        .with_label("extended here")
        .with_help("`extends` is relative to the directory of the file that says it")
    })?;
    let parent_canonical = std::fs::canonicalize(&parent_shown).unwrap_or(parent_shown.clone());
    if let Some(first) = chain.iter().position(|l| l.canonical == parent_canonical) {
        let cycle: Vec<String> = chain[first..]
            .iter()
            .map(|l| l.shown.display().to_string())
            .chain(std::iter::once(parent_shown.display().to_string()))
            .collect();
        return Err(PipelineDiagnostic::new(
            at,
            format!("`extends` cycle: {}", cycle.join(" -> ")),
        )
        .with_label("this closes the cycle")
        .into());
    }
    let parent = load_file(SourceFile::new(parent_shown, parent_text), chain)?;
    Ok(merge(parent, node))
}
