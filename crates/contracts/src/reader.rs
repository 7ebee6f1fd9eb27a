//! Typed reading of a located TOML tree, one table at a time.
//!
//! [`TableReader`] is given the keys a table may hold up front, so that an
//! unknown key (usually a typo, and the cause of a "missing key" error that
//! would follow) is reported first, at the key, with the keys that are
//! allowed. Each getter reports a wrong type at the value, and a missing key
//! at the table it is missing from.

use std::path::{Path, PathBuf};

use crate::document::{Node, Table, Value};
use crate::error::{ContractsError, PipelineDiagnostic};
use crate::source::{Located, Location, normalize};

pub(crate) type Result<T> = std::result::Result<T, ContractsError>;

/// Reads one table; `name` is how messages refer to it, e.g. `[camera]`.
pub(crate) struct TableReader<'a> {
    pub name: String,
    pub table: &'a Table,
    pub at: &'a Location,
}

impl<'a> TableReader<'a> {
    /// Read `node` as a table allowing only `allowed` keys.
    pub fn new(node: &'a Node, name: impl Into<String>, allowed: &[&str]) -> Result<Self> {
        let name = name.into();
        let Value::Table(table) = &node.value else {
            return Err(type_error(node, &format!("{name} must be a table")));
        };
        for (key, entry) in &table.entries {
            if !allowed.contains(&key.as_str()) {
                let mut diagnostic = PipelineDiagnostic::new(
                    entry.key_at.clone(),
                    format!("unknown key `{key}` in {name}"),
                )
                .with_label("unknown key");
                diagnostic = match closest(key, allowed) {
                    Some(near) => diagnostic.with_help(format!(
                        "did you mean `{near}`? {name} takes: {}",
                        allowed.join(", ")
                    )),
                    None => diagnostic.with_help(format!("{name} takes: {}", allowed.join(", "))),
                };
                return Err(diagnostic.into());
            }
        }
        Ok(TableReader {
            name,
            table,
            at: &node.at,
        })
    }

    pub fn get(&self, key: &str) -> Option<&'a Node> {
        self.table.entries.get(key).map(|e| &e.node)
    }

    pub fn key_at(&self, key: &str) -> Option<&'a Location> {
        self.table.entries.get(key).map(|e| &e.key_at)
    }

    pub fn has(&self, key: &str) -> bool {
        self.table.entries.contains_key(key)
    }

    pub fn required(&self, key: &str) -> Result<&'a Node> {
        self.get(key).ok_or_else(|| self.missing(key))
    }

    /// The error for a missing key, at the table's header.
    pub fn missing(&self, key: &str) -> ContractsError {
        PipelineDiagnostic::new(
            self.at.clone(),
            format!("missing key `{key}` in {}", self.name),
        )
        .with_label(format!("{} is here", self.name))
        .into()
    }

    pub fn string(&self, key: &str) -> Result<Located<String>> {
        as_string(self.required(key)?, &self.field(key))
    }

    pub fn opt_string(&self, key: &str) -> Result<Option<Located<String>>> {
        self.get(key)
            .map(|n| as_string(n, &self.field(key)))
            .transpose()
    }

    /// A path, resolved against the directory of the file that wrote it.
    pub fn path(&self, key: &str) -> Result<Located<PathBuf>> {
        let s = self.string(key)?;
        non_empty(&s, &self.field(key))?;
        Ok(resolve_path(s))
    }

    pub fn opt_path(&self, key: &str) -> Result<Option<Located<PathBuf>>> {
        match self.opt_string(key)? {
            Some(s) => {
                non_empty(&s, &self.field(key))?;
                Ok(Some(resolve_path(s)))
            }
            None => Ok(None),
        }
    }

    pub fn integer(&self, key: &str) -> Result<Located<i64>> {
        as_integer(self.required(key)?, &self.field(key))
    }

    /// A non-negative integer that fits in `u32`.
    pub fn opt_u32(&self, key: &str) -> Result<Option<Located<u32>>> {
        self.get(key)
            .map(|n| as_u32(n, &self.field(key)))
            .transpose()
    }

    pub fn u32(&self, key: &str) -> Result<Located<u32>> {
        as_u32(self.required(key)?, &self.field(key))
    }

    pub fn float(&self, key: &str) -> Result<Located<f64>> {
        as_float(self.required(key)?, &self.field(key))
    }

    pub fn opt_float(&self, key: &str) -> Result<Option<Located<f64>>> {
        self.get(key)
            .map(|n| as_float(n, &self.field(key)))
            .transpose()
    }

    pub fn array(&self, key: &str) -> Result<(&'a [Node], &'a Location)> {
        as_array(self.required(key)?, &self.field(key))
    }

    pub fn opt_array(&self, key: &str) -> Result<Option<(&'a [Node], &'a Location)>> {
        self.get(key)
            .map(|n| as_array(n, &self.field(key)))
            .transpose()
    }

    /// How messages name a key of this table, e.g. `fx` in `[camera]`.
    pub fn field(&self, key: &str) -> String {
        format!("`{key}` in {}", self.name)
    }
}

pub(crate) fn type_error(node: &Node, message: &str) -> ContractsError {
    PipelineDiagnostic::new(
        node.at.clone(),
        format!("{message}, found {}", node.value.type_name()),
    )
    .with_label(format!("this is {}", node.value.type_name()))
    .into()
}

pub(crate) fn as_string(node: &Node, field: &str) -> Result<Located<String>> {
    match &node.value {
        Value::String(s) => Ok(Located::new(s.clone(), node.at.clone())),
        _ => Err(type_error(node, &format!("{field} must be a string"))),
    }
}

pub(crate) fn as_integer(node: &Node, field: &str) -> Result<Located<i64>> {
    match &node.value {
        Value::Integer(i) => Ok(Located::new(*i, node.at.clone())),
        _ => Err(type_error(node, &format!("{field} must be an integer"))),
    }
}

pub(crate) fn as_u32(node: &Node, field: &str) -> Result<Located<u32>> {
    let i = as_integer(node, field)?;
    u32::try_from(i.value)
        .map(|v| Located::new(v, i.at.clone()))
        .map_err(|_| {
            ContractsError::at(
                &i.at,
                format!(
                    "{field} must be between 0 and {}, got {}",
                    u32::MAX,
                    i.value
                ),
            )
        })
}

/// A float; an integer is accepted where a float is expected (`fx = 600`).
pub(crate) fn as_float(node: &Node, field: &str) -> Result<Located<f64>> {
    let v = match &node.value {
        Value::Float(f) => *f,
        Value::Integer(i) => *i as f64,
        _ => return Err(type_error(node, &format!("{field} must be a number"))),
    };
    if !v.is_finite() {
        return Err(ContractsError::at(
            &node.at,
            format!("{field} must be finite, got {v}"),
        ));
    }
    Ok(Located::new(v, node.at.clone()))
}

pub(crate) fn as_array<'a>(node: &'a Node, field: &str) -> Result<(&'a [Node], &'a Location)> {
    match &node.value {
        Value::Array(items) => Ok((items, &node.at)),
        _ => Err(type_error(node, &format!("{field} must be an array"))),
    }
}

/// An array of exactly `N` numbers.
pub(crate) fn float_array<const N: usize>(node: &Node, field: &str) -> Result<[f64; N]> {
    let (items, at) = as_array(node, field)?;
    if items.len() != N {
        return Err(ContractsError::at(
            at,
            format!("{field} must have {N} numbers, got {}", items.len()),
        ));
    }
    let mut out = [0.0; N];
    for (slot, item) in out.iter_mut().zip(items) {
        *slot = as_float(item, &format!("each element of {field}"))?.value;
    }
    Ok(out)
}

/// An array of strings, each located.
pub(crate) fn string_array(items: &[Node], field: &str) -> Result<Vec<Located<String>>> {
    items
        .iter()
        .map(|item| as_string(item, &format!("each element of {field}")))
        .collect()
}

fn non_empty(s: &Located<String>, field: &str) -> Result<()> {
    if s.value.trim().is_empty() {
        return Err(ContractsError::at(
            &s.at,
            format!("{field} must not be empty"),
        ));
    }
    Ok(())
}

fn resolve_path(s: Located<String>) -> Located<PathBuf> {
    let base = s.at.path().parent().unwrap_or(Path::new(""));
    let path = normalize(&base.join(&s.value));
    Located::new(path, s.at)
}

/// The allowed key nearest to a misspelt one, if it is near enough to be a typo.
fn closest<'k>(key: &str, allowed: &[&'k str]) -> Option<&'k str> {
    allowed
        .iter()
        .map(|a| (edit_distance(key, a), *a))
        .filter(|(d, a)| *d <= 2.max(a.len() / 3))
        .min_by_key(|(d, _)| *d)
        .map(|(_, a)| a)
}

fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut diagonal = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let above = row[j + 1];
            row[j + 1] = (above + 1)
                .min(row[j] + 1)
                .min(diagonal + usize::from(ca != *cb));
            diagonal = above;
        }
    }
    row[b.len()]
}
