//! The result tables agree with the committed artefacts: in the README's
//! summary table and on `docs/results.md` (the Bridge, instructed, LIBERO
//! tables), every table row whose last cell names a `docs/results/<dir>/`
//! artefact shows that summary's per-task success rates, its average, its
//! overall rate and count and its failure counts, as `pvla run` rounds them.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The cells of a Markdown table row (`\|` is a literal bar inside a cell).
fn cells(line: &str) -> Vec<String> {
    let inner = line.trim().trim_start_matches('|').trim_end_matches('|');
    inner
        .replace("\\|", "\u{0}")
        .split('|')
        .map(|c| c.replace('\u{0}', "|").trim().to_string())
        .collect()
}

/// A number cell without its emphasis.
fn number(cell: &str) -> String {
    cell.trim_matches('*').to_string()
}

/// The task whose key names this column's object: the canonical suite's
/// `stack_cube`, the instructed suite's `instructed_green_block` (its tasks
/// are keyed by the named source).
fn task_for(column: &str) -> Option<&'static str> {
    match column {
        "Spoon" => Some("spoon"),
        "Carrot" => Some("carrot"),
        "Stack" => Some("stack"),
        "Green block" => Some("green_block"),
        "Eggplant" => Some("eggplant"),
        _ => None,
    }
}

/// The pages whose tables hold figures, from the workspace root.
const PAGES: [&str; 2] = ["README.md", "docs/results.md"];

/// Check every artefact row of `page`; the artefacts checked.
fn check_page(root: &Path, page: &str) -> Vec<String> {
    let text = std::fs::read_to_string(root.join(page)).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let mut header: Option<Vec<String>> = None;
    let mut checked = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let at = format!("{page}:{}", i + 1);
        if !line.trim_start().starts_with('|') {
            header = None;
            continue;
        }
        if lines
            .get(i + 1)
            .is_some_and(|next| next.trim_start().starts_with("|---"))
        {
            header = Some(cells(line));
            continue;
        }
        if line.trim_start().starts_with("|---") {
            continue;
        }
        let Some(head) = &header else { continue };
        let row = cells(line);
        let Some(last) = row.last() else { continue };
        let Some(dir) = last
            .strip_prefix('`')
            .and_then(|c| c.strip_suffix("/`"))
            .filter(|d| !d.contains(' '))
        else {
            continue;
        };
        let path = root.join("docs/results").join(dir).join("summary.json");
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
            panic!("{at}: names artefact `{dir}/`, but {}: {e}", path.display())
        });
        let summary: serde_json::Value = serde_json::from_str(&text).unwrap();
        let tasks = summary["tasks"].as_array().unwrap();
        let column = |col: &str| head.iter().position(|h| h == col);
        let mut figures = 0;
        for (c, name) in head.iter().enumerate() {
            let Some(object) = task_for(name) else {
                continue;
            };
            let task = tasks
                .iter()
                .find(|t| t["task"].as_str().unwrap().contains(object))
                .unwrap_or_else(|| panic!("{}: no {object} task", path.display()));
            let want = format!("{:.1}", task["success_rate"].as_f64().unwrap());
            assert_eq!(number(&row[c]), want, "{at}: {name} of `{dir}/`");
            figures += 1;
        }
        let average = summary["average_success_rate"].as_f64().unwrap();
        if let Some(c) = column("Avg") {
            assert_eq!(
                number(&row[c]),
                format!("{average:.1}"),
                "{at}: Avg of `{dir}/`"
            );
            figures += 1;
        }
        // The whole run: its rate and its successes of its episodes.
        if let Some(c) = column("success") {
            assert_eq!(
                number(&row[c]),
                format!("{average:.1}%"),
                "{at}: success of `{dir}/`"
            );
            figures += 1;
        }
        if let Some(c) = column("episodes") {
            let successes: u64 = tasks.iter().map(|t| t["successes"].as_u64().unwrap()).sum();
            let episodes = summary["episodes"].as_u64().unwrap();
            assert_eq!(
                row[c],
                format!("{successes}/{episodes}"),
                "{at}: episodes of `{dir}/`"
            );
            figures += 1;
        }
        // "failed at grasp / transfer / place / planning[ / other]": summed over tasks.
        if let Some(c) = head.iter().position(|h| h.starts_with("failed at ")) {
            let kinds: Vec<String> = head[c]["failed at ".len()..]
                .split(" / ")
                .map(str::to_string)
                .collect();
            let counts: Vec<String> = kinds
                .iter()
                .map(|k| {
                    tasks
                        .iter()
                        .map(|t| t["failures"][k.as_str()].as_u64().unwrap())
                        .sum::<u64>()
                        .to_string()
                })
                .collect();
            assert_eq!(row[c], counts.join(" / "), "{at}: failures of `{dir}/`");
            figures += 1;
        }
        assert!(
            figures > 0,
            "{at}: a row names `{dir}/` but shows none of its figures in a column this test knows"
        );
        checked.push(dir.to_string());
    }
    checked
}

#[test]
fn result_tables_equal_their_summaries() {
    let root = workspace_root();
    let mut checked = Vec::new();
    for page in PAGES {
        checked.extend(check_page(&root, page));
    }
    // The main job, its randomized seed, the ablations, the other executors
    // and suites, and LIBERO: a page that lost its artefact links fails here.
    for required in [
        "main",
        "random_2027",
        "ablation_ofg_pointing",
        "ablation_text_text",
        "curobo_metal",
        "c_executor",
        "cartesian",
        "instructed",
        "libero/model_spatial",
        "libero/model_object",
        "libero/oracle_spatial",
        "libero/oracle_object",
    ] {
        assert!(
            checked.iter().any(|d| d == required),
            "no row of {PAGES:?} names `{required}/`; checked {checked:?}"
        );
    }
}

#[test]
fn the_readme_summary_is_checked() {
    let checked = check_page(&workspace_root(), "README.md");
    for required in ["main", "libero/model_spatial", "libero/model_object"] {
        assert!(
            checked.iter().any(|d| d == required),
            "the README's summary table lost `{required}/`; it has {checked:?}"
        );
    }
}
