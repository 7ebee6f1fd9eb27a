//! `docs/pipeline.md` against the reader: every table the page documents
//! takes exactly the keys the page lists.
//!
//! Two sides are compared with the page. The key lists of
//! `pvla_contracts::pipeline::schema::tables` (what the readers are built
//! from), and the reader itself, asked black-box: a pipeline with an
//! unlisted key in a table is refused with the keys that table takes, which
//! is what the reader accepts whatever list it was built from. The
//! `[grasp]` rows are also held to the one key table, `GRASP_NUMBERS`:
//! their defaults and meanings.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

mod common;
use pvla_contracts::pipeline::schema::{self, TableKeys};
use pvla_contracts::pipeline::{
    DEFAULT_MAX_CALLS, DEFAULT_REMOTE_TIMEOUT_MS, GRASP_NUMBERS, RELEASE_OVER,
};
use pvla_geometry::GraspOptions;

fn page() -> (PathBuf, String) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/pipeline.md");
    let text = std::fs::read_to_string(&path).unwrap();
    (path, text)
}

/// The code spans of `text`, in order.
fn code_spans(text: &str) -> Vec<&str> {
    text.split('`').skip(1).step_by(2).collect()
}

/// The cells of a Markdown table row.
fn cells(line: &str) -> Vec<&str> {
    line.trim()
        .trim_start_matches('|')
        .trim_end_matches('|')
        .split('|')
        .map(str::trim)
        .collect()
}

/// One documented table: its rows by key (the row's cells), in page order.
#[derive(Debug, Default)]
struct Documented {
    line: usize,
    rows: Vec<(String, Vec<String>)>,
}

/// The page's tables, keyed by (table, kind). A table is a `### ` heading
/// whose first code span names it (`[grasp]`, `[heads.<name>]`), with its
/// kind, if any, in the second (`kind = "ofg"`), followed by a
/// `| key | type | default | meaning |` table whose first cells are keys.
fn documented(text: &str) -> BTreeMap<(String, Option<String>), Documented> {
    let mut out = BTreeMap::new();
    let mut current: Option<(String, Option<String>)> = None;
    for (i, line) in text.lines().enumerate() {
        if let Some(heading) = line.strip_prefix("### ") {
            let spans = code_spans(heading);
            let table = spans
                .first()
                .unwrap_or_else(|| panic!("pipeline.md:{}: a ### heading names no table", i + 1));
            let kind = spans.get(1).map(|k| {
                k.strip_prefix("kind = \"")
                    .and_then(|k| k.strip_suffix('"'))
                    .unwrap_or_else(|| panic!("pipeline.md:{}: kind span `{k}`", i + 1))
                    .to_string()
            });
            let key = (table.to_string(), kind);
            assert!(
                !out.contains_key(&key),
                "pipeline.md:{}: {key:?} documented twice",
                i + 1
            );
            out.insert(
                key.clone(),
                Documented {
                    line: i + 1,
                    rows: Vec::new(),
                },
            );
            current = Some(key);
            continue;
        }
        if line.starts_with("## ") {
            current = None;
            continue;
        }
        let Some(key) = &current else { continue };
        if !line.trim_start().starts_with('|') {
            continue;
        }
        let row = cells(line);
        if row[0] == "key" {
            assert_eq!(
                row,
                ["key", "type", "default", "meaning"],
                "pipeline.md:{}: the columns of {key:?}",
                i + 1
            );
            continue;
        }
        if row[0].starts_with("---") {
            continue;
        }
        let name = row[0]
            .strip_prefix('`')
            .and_then(|k| k.strip_suffix('`'))
            .unwrap_or_else(|| panic!("pipeline.md:{}: the key cell is not `code`", i + 1));
        let rows = &mut out.get_mut(key).unwrap().rows;
        assert!(
            !rows.iter().any(|(k, _)| k == name),
            "pipeline.md:{}: `{name}` listed twice in {key:?}",
            i + 1
        );
        rows.push((
            name.to_string(),
            row.iter().map(|c| c.to_string()).collect(),
        ));
    }
    out
}

fn schema_by_table() -> BTreeMap<(String, Option<String>), TableKeys> {
    schema::tables()
        .into_iter()
        .map(|t| ((t.table.to_string(), t.kind.map(str::to_string)), t))
        .collect()
}

#[test]
fn the_page_documents_every_table_and_only_the_tables_there_are() {
    let (_, text) = page();
    let page: Vec<_> = documented(&text).into_keys().collect();
    let code: Vec<_> = schema_by_table().into_keys().collect();
    assert_eq!(page, code, "tables on docs/pipeline.md vs schema::tables()");
}

#[test]
fn each_documented_table_lists_exactly_the_schemas_keys() {
    let (_, text) = page();
    let page = documented(&text);
    for (id, table) in schema_by_table() {
        let Some(doc) = page.get(&id) else { continue };
        let mut listed: Vec<&str> = doc.rows.iter().map(|(k, _)| k.as_str()).collect();
        let mut keys = table.keys.clone();
        listed.sort_unstable();
        keys.sort_unstable();
        assert_eq!(
            listed, keys,
            "docs/pipeline.md:{}: keys of {id:?} (left: the page, right: the reader)",
            doc.line
        );
    }
}

const UNLISTED: &str = "zz_unlisted";

/// The child file that puts [`UNLISTED`] into one table, and how the
/// reader's messages name that table.
fn child_with_unlisted(table: &str, kind: Option<&str>) -> (String, String) {
    let k = format!("{UNLISTED} = 1\n");
    let (text, name) = match (table, kind) {
        ("the pipeline", None) => (k.clone(), "the pipeline".to_string()),
        ("[heads.<name>]", Some(kind)) => (
            format!("[heads.extra]\nkind = \"{kind}\"\n{k}"),
            "[heads.extra]".to_string(),
        ),
        ("[contract.slots.<name>]", None) => (
            format!("[contract.slots.pick]\n{k}"),
            "[contract.slots.pick]".to_string(),
        ),
        ("[camera.robot_from_camera]", None) => (
            format!(
                "[camera]\nwidth = 640\nheight = 480\nfx = 600\nfy = 600\ncx = 320\ncy = 240\n\
                 [camera.robot_from_camera]\n{k}"
            ),
            table.to_string(),
        ),
        ("[world]", None) => (
            format!("[world]\nbuiltin = \"widowx-sim\"\n{k}"),
            table.to_string(),
        ),
        ("[transport]", None) => (
            format!("[transport]\nkind = \"local\"\n{k}"),
            table.to_string(),
        ),
        ("[transport.zenoh]", None) => (
            format!("[transport]\nkind = \"zenoh\"\n[transport.zenoh]\n{k}"),
            table.to_string(),
        ),
        ("[transport.lcm]", None) => (
            format!("[transport]\nkind = \"lcm\"\n[transport.lcm]\n{k}"),
            table.to_string(),
        ),
        (
            "[backbone]" | "[contract]" | "[camera]" | "[camera.depth]" | "[executor]" | "[grasp]"
            | "[run]",
            None,
        ) => (format!("{table}\n{k}"), table.to_string()),
        other => panic!("no child puts a key into {other:?}: add one here"),
    };
    (text, name)
}

/// The keys the reader says `table` takes, asked with an unlisted key.
fn keys_the_reader_takes(table: &str, kind: Option<&str>) -> Vec<String> {
    let (child, name) = child_with_unlisted(table, kind);
    let err = common::load_child(&child).expect_err("an unlisted key is refused");
    let message = err.to_string();
    assert_eq!(
        message,
        format!("unknown key `{UNLISTED}` in {name}"),
        "{table} {kind:?}"
    );
    let help = miette::Diagnostic::help(&err).unwrap().to_string();
    let (_, list) = help
        .split_once(" takes: ")
        .unwrap_or_else(|| panic!("{table}: help without the keys: {help}"));
    let mut keys: Vec<String> = list.split(", ").map(str::to_string).collect();
    keys.sort_unstable();
    keys
}

#[test]
fn the_reader_takes_exactly_the_keys_the_page_lists() {
    let (_, text) = page();
    for ((table, kind), doc) in documented(&text) {
        let mut listed: Vec<String> = doc.rows.iter().map(|(k, _)| k.clone()).collect();
        listed.sort_unstable();
        assert_eq!(
            listed,
            keys_the_reader_takes(&table, kind.as_deref()),
            "docs/pipeline.md:{}: keys of {table} {kind:?} (left: the page, right: the reader)",
            doc.line
        );
    }
}

/// The rows of one documented table by key.
fn rows_of(table: &str) -> BTreeMap<String, Vec<String>> {
    let (_, text) = page();
    let page = documented(&text);
    page[&(table.to_string(), None)]
        .rows
        .iter()
        .cloned()
        .collect()
}

/// The number in a default cell: its first code span.
fn default_number(row: &[String]) -> f64 {
    let span = code_spans(&row[2])
        .first()
        .copied()
        .unwrap_or_else(|| panic!("default `{}` has no `number`", row[2]))
        .to_string();
    span.parse()
        .unwrap_or_else(|e| panic!("default `{span}`: {e}"))
}

#[test]
fn grasp_rows_are_the_grasp_table_with_its_defaults() {
    let rows = rows_of("[grasp]");
    let defaults = GraspOptions::default();
    for number in GRASP_NUMBERS {
        let row = &rows[number.key];
        assert_eq!(
            default_number(row),
            number.value(&defaults),
            "default of `{}` in [grasp]",
            number.key
        );
        assert!(
            row[3].starts_with(number.meaning),
            "the meaning of `{}` should open with the table's: {:?}, got {:?}",
            number.key,
            number.meaning,
            row[3]
        );
    }
    assert!(rows.contains_key(RELEASE_OVER));
    assert_eq!(rows.len(), GRASP_NUMBERS.len() + 1);
}

#[test]
fn component_defaults_are_the_readers() {
    for table in ["[world]", "[executor]"] {
        let rows = rows_of(table);
        assert_eq!(
            default_number(&rows["timeout_ms"]),
            DEFAULT_REMOTE_TIMEOUT_MS as f64,
            "{table} timeout_ms"
        );
    }
    assert_eq!(
        default_number(&rows_of("[executor]")["max_calls"]),
        f64::from(DEFAULT_MAX_CALLS)
    );
}

#[test]
fn no_cell_is_a_paragraph() {
    let (_, text) = page();
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with('|') {
            for cell in cells(line) {
                assert!(
                    cell.chars().count() <= 300,
                    "docs/pipeline.md:{}: a cell of {} characters: put it in a paragraph",
                    i + 1,
                    cell.chars().count()
                );
            }
        }
    }
}
