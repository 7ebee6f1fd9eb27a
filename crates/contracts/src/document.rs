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
/// (backbone, heads, transport) or `policy` (depth), which executor source
/// it sets (`builtin`, `plugin`, `remote`), or whether a camera is a
/// `preset` or explicit.
fn variant(table: &Table) -> Option<String> {
    let has = |k: &str| table.entries.contains_key(k);
    for selector in ["kind", "policy"] {
        if let Some(Value::String(v)) = table.entries.get(selector).map(|e| &e.node.value) {
            return Some(format!("{selector} {v}"));
        }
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

/// The sha256 (hex) of the merged tree's values, keys in order, without
/// `[run] output`: two pipelines that would run the same thing (shards of
/// one run written to different directories, a file and a child that only
/// moves the output) have the same fingerprint; any other difference of a
/// value changes it. Locations, comments and formatting do not count.
pub(crate) fn fingerprint(root: &Node) -> String {
    use sha2::{Digest, Sha256};
    let mut text = String::new();
    render(&root.value, &mut Vec::new(), &mut text);
    Sha256::digest(text.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// `value` in one canonical form; `path` is the key path to it.
fn render(value: &Value, path: &mut Vec<String>, out: &mut String) {
    match value {
        Value::String(s) => out.push_str(&format!("s{s:?}")),
        Value::Integer(i) => out.push_str(&format!("i{i}")),
        // The bits: 0.1 and 0.10000000000000001 are the same float.
        Value::Float(f) => out.push_str(&format!("f{:016x}", f.to_bits())),
        Value::Boolean(b) => out.push_str(&format!("b{b}")),
        Value::Datetime(d) => out.push_str(&format!("d{d:?}")),
        Value::Array(items) => {
            out.push('[');
            for item in items {
                render(&item.value, path, out);
                out.push(',');
            }
            out.push(']');
        }
        Value::Table(table) => {
            out.push('{');
            for (key, entry) in &table.entries {
                if path.len() == 1 && path[0] == "run" && key == "output" {
                    continue;
                }
                out.push_str(&format!("{key:?}="));
                path.push(key.clone());
                render(&entry.node.value, path, out);
                path.pop();
                out.push(';');
            }
            out.push('}');
        }
    }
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
    let depth = chain.len();
    let parent = load_file(
        SourceFile::in_chain(parent_shown, parent_text, depth),
        chain,
    )?;
    Ok(merge(parent, node))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    fn get<'a>(node: &'a Node, path: &[&str]) -> &'a Node {
        path.iter().fold(node, |n, key| match &n.value {
            Value::Table(t) => &t.entries[*key].node,
            other => panic!("{key}: not a table but {}", other.type_name()),
        })
    }

    fn string(node: &Node) -> &str {
        match &node.value {
            Value::String(s) => s,
            other => panic!("not a string but {}", other.type_name()),
        }
    }

    #[test]
    fn child_overrides_keys_and_tables_merge_deeply() {
        let dir = tempfile::tempdir().unwrap();
        write(
            dir.path(),
            "base.toml",
            "[a]\nx = 1\ny = \"base\"\nlist = [1, 2]\n[a.inner]\nkeep = true\n",
        );
        let child = write(
            dir.path(),
            "child.toml",
            "extends = \"base.toml\"\n[a]\ny = \"child\"\nlist = [3]\n[a.inner]\nadded = 1\n",
        );
        let root = load(&child).unwrap();
        assert!(matches!(get(&root, &["a", "x"]).value, Value::Integer(1)));
        assert_eq!(string(get(&root, &["a", "y"])), "child");
        let Value::Array(list) = &get(&root, &["a", "list"]).value else {
            panic!("list is not an array")
        };
        assert_eq!(list.len(), 1, "arrays are replaced, not appended");
        assert!(matches!(
            get(&root, &["a", "inner", "keep"]).value,
            Value::Boolean(true)
        ));
        assert!(matches!(
            get(&root, &["a", "inner", "added"]).value,
            Value::Integer(1)
        ));
        // `extends` itself is consumed, not merged.
        let Value::Table(top) = &root.value else {
            panic!()
        };
        assert!(!top.entries.contains_key("extends"));
    }

    #[test]
    fn each_value_keeps_the_file_it_came_from() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "base.toml", "[a]\nx = 1\n");
        let child = write(
            dir.path(),
            "child.toml",
            "extends = \"base.toml\"\n\n[a]\ny = 2\n",
        );
        let root = load(&child).unwrap();
        let x = get(&root, &["a", "x"]);
        assert!(x.at.path().ends_with("base.toml"));
        assert_eq!(x.at.line_column(), (2, 5));
        let y = get(&root, &["a", "y"]);
        assert!(y.at.path().ends_with("child.toml"));
        assert_eq!(y.at.line_column(), (4, 5));
    }

    #[test]
    fn the_fingerprint_is_of_the_values_without_the_output() {
        let dir = tempfile::tempdir().unwrap();
        let base = "[run]\noutput = \"runs/a\"\nepisodes = 4\n[grasp]\nx = 0.1\n";
        let a = write(dir.path(), "a.toml", base);
        let moved = write(
            dir.path(),
            "moved.toml",
            "# another output, the same run\nextends = \"a.toml\"\n[run]\noutput = \"runs/b\"\n",
        );
        let same_float = write(
            dir.path(),
            "f.toml",
            "extends = \"a.toml\"\n[grasp]\nx = 0.10\n",
        );
        let other = write(
            dir.path(),
            "o.toml",
            "extends = \"a.toml\"\n[run]\nepisodes = 5\n",
        );
        let print = |p: &Path| fingerprint(&load(p).unwrap());
        assert_eq!(print(&a).len(), 64);
        assert_eq!(print(&a), print(&moved));
        assert_eq!(print(&a), print(&same_float));
        assert_ne!(print(&a), print(&other));
    }

    #[test]
    fn chains_of_extends_compose_in_order() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        write(dir.path(), "root.toml", "v = \"root\"\nr = 1\n");
        write(
            dir.path(),
            "sub/mid.toml",
            "extends = \"../root.toml\"\nv = \"mid\"\nm = 1\n",
        );
        let leaf = write(
            dir.path(),
            "leaf.toml",
            "extends = \"sub/mid.toml\"\nv = \"leaf\"\n",
        );
        let root = load(&leaf).unwrap();
        assert_eq!(string(get(&root, &["v"])), "leaf");
        assert!(matches!(get(&root, &["r"]).value, Value::Integer(1)));
        assert!(matches!(get(&root, &["m"]).value, Value::Integer(1)));
        // `..` is resolved in displayed paths.
        assert_eq!(
            get(&root, &["r"]).at.path(),
            normalize(&dir.path().join("root.toml"))
        );
    }

    #[test]
    fn a_changed_kind_replaces_the_table() {
        let dir = tempfile::tempdir().unwrap();
        write(
            dir.path(),
            "base.toml",
            "[head]\nkind = \"ofg\"\nheatmap = [64, 64]\n[exec]\nbuiltin = \"sim\"\n",
        );
        let child = write(
            dir.path(),
            "child.toml",
            "extends = \"base.toml\"\n[head]\nkind = \"attention\"\n[exec]\nremote = \"pvla/executor/x\"\n",
        );
        let root = load(&child).unwrap();
        let Value::Table(head) = &get(&root, &["head"]).value else {
            panic!()
        };
        assert_eq!(head.entries.keys().collect::<Vec<_>>(), ["kind"]);
        let Value::Table(exec) = &get(&root, &["exec"]).value else {
            panic!()
        };
        assert_eq!(exec.entries.keys().collect::<Vec<_>>(), ["remote"]);
    }

    #[test]
    fn the_same_kind_still_merges() {
        let dir = tempfile::tempdir().unwrap();
        write(
            dir.path(),
            "base.toml",
            "[head]\nkind = \"ofg\"\nheatmap = [64, 64]\n",
        );
        let child = write(
            dir.path(),
            "child.toml",
            "extends = \"base.toml\"\n[head]\nkind = \"ofg\"\nlora = \"ofg\"\n",
        );
        let root = load(&child).unwrap();
        let Value::Table(head) = &get(&root, &["head"]).value else {
            panic!()
        };
        assert_eq!(head.entries.len(), 3);
    }

    #[test]
    fn a_cycle_is_an_error_naming_the_chain() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "a.toml", "extends = \"b.toml\"\n");
        write(dir.path(), "b.toml", "extends = \"c.toml\"\n");
        write(
            dir.path(),
            "c.toml",
            "# back to the start\nextends = \"a.toml\"\n",
        );
        let err = load(&dir.path().join("a.toml")).unwrap_err();
        let message = err.to_string();
        assert!(message.starts_with("`extends` cycle: "), "{message}");
        let chain: Vec<&str> = message
            .trim_start_matches("`extends` cycle: ")
            .split(" -> ")
            .map(|p| p.rsplit('/').next().unwrap())
            .collect();
        assert_eq!(chain, ["a.toml", "b.toml", "c.toml", "a.toml"]);
        let at = err.location().unwrap();
        assert!(at.path().ends_with("c.toml"));
        assert_eq!(at.line_column(), (2, 11));
    }

    #[test]
    fn a_file_extending_itself_is_a_cycle() {
        let dir = tempfile::tempdir().unwrap();
        let me = write(dir.path(), "me.toml", "extends = \"./me.toml\"\n");
        let err = load(&me).unwrap_err();
        assert!(err.to_string().contains("`extends` cycle"), "{err}");
    }

    #[test]
    fn extends_must_be_a_readable_string() {
        let dir = tempfile::tempdir().unwrap();
        let bad = write(dir.path(), "bad.toml", "extends = 3\n");
        let err = load(&bad).unwrap_err();
        assert!(
            err.to_string().contains("`extends` must be a string"),
            "{err}"
        );
        assert_eq!(err.location().unwrap().line_column(), (1, 11));
        let missing = write(dir.path(), "missing.toml", "\nextends = \"nope.toml\"\n");
        let err = load(&missing).unwrap_err();
        assert!(err.to_string().contains("nope.toml"), "{err}");
        assert_eq!(err.location().unwrap().line_column(), (2, 11));
    }

    #[test]
    fn syntax_errors_are_located() {
        let dir = tempfile::tempdir().unwrap();
        let bad = write(dir.path(), "bad.toml", "a = 1\nb = = 2\n");
        let err = load(&bad).unwrap_err();
        assert!(err.to_string().starts_with("TOML syntax error"), "{err}");
        assert_eq!(err.location().unwrap().line_column().0, 2);
        let dup = write(dir.path(), "dup.toml", "[t]\nk = 1\n[t]\nk = 2\n");
        let err = load(&dup).unwrap_err();
        assert!(err.to_string().contains("duplicate key `t`"), "{err}");
        assert_eq!(err.location().unwrap().line_column(), (3, 2));
    }

    #[test]
    fn integers_that_do_not_fit_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let big = write(dir.path(), "big.toml", "n = 0xffffffffffffffff\n");
        let err = load(&big).unwrap_err();
        assert!(err.to_string().contains("does not fit in 64 bits"), "{err}");
    }
}
