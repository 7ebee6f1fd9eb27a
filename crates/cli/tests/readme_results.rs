//! The README's result tables agree with the committed artefacts: every
//! table row whose last cell names a `docs/results/<dir>/` artefact shows
//! that summary's per-task success rates, its average and its failure
//! counts, as `pvla run` rounds them.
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

#[test]
fn readme_tables_equal_their_summaries() {
    let root = workspace_root();
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let lines: Vec<&str> = readme.lines().collect();
    let mut header: Option<Vec<String>> = None;
    let mut checked = Vec::new();
    for (i, line) in lines.iter().enumerate() {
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
            panic!(
                "README.md:{}: names artefact `{dir}/`, but {}: {e}",
                i + 1,
                path.display()
            )
        });
        let summary: serde_json::Value = serde_json::from_str(&text).unwrap();
        let tasks = summary["tasks"].as_array().unwrap();
        let at = |col: &str| head.iter().position(|h| h == col);
        for (c, column) in head.iter().enumerate() {
            let Some(object) = task_for(column) else {
                continue;
            };
            let task = tasks
                .iter()
                .find(|t| t["task"].as_str().unwrap().contains(object))
                .unwrap_or_else(|| panic!("{}: no {object} task", path.display()));
            let want = format!("{:.1}", task["success_rate"].as_f64().unwrap());
            assert_eq!(
                number(&row[c]),
                want,
                "README.md:{}: {column} of `{dir}/`",
                i + 1
            );
        }
        let avg = at("Avg").unwrap_or_else(|| panic!("README.md:{}: no Avg column", i + 1));
        let want = format!("{:.1}", summary["average_success_rate"].as_f64().unwrap());
        assert_eq!(
            number(&row[avg]),
            want,
            "README.md:{}: Avg of `{dir}/`",
            i + 1
        );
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
            assert_eq!(
                row[c],
                counts.join(" / "),
                "README.md:{}: failures of `{dir}/`",
                i + 1
            );
        }
        checked.push(dir.to_string());
    }
    // The main job, its randomized seed, the ablations and the other
    // executors and suites: a README that lost its artefact links fails here.
    for required in [
        "main",
        "random_2027",
        "ablation_ofg_pointing",
        "ablation_text_text",
        "curobo_metal",
        "c_executor",
        "instructed",
    ] {
        assert!(
            checked.iter().any(|d| d == required),
            "no README row names `{required}/`; checked {checked:?}"
        );
    }
}
