//! Robustness corpus: 10,000 mutations of valid pipeline files (byte flips,
//! truncations, deleted, swapped and duplicated lines, duplicated tables,
//! inserted TOML punctuation) go through `pvla check`'s reading of a file
//! (parse, inheritance, every rule with its location); the first
//! [`FULLY_CHECKED`] that load are also checked the way `pvla run` opens
//! them (model, world, executor: about a second each in a debug build, so not
//! all of them). None may panic; each is either valid or refused with a
//! message. A sample also goes through the `pvla check` binary itself, which
//! must end with 0 (valid) or 1 (refused), never a panic or a signal.
#![allow(clippy::unwrap_used)]

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::process::Command;

// The built-in world and executors register themselves with `inventory`;
// naming the crates links them into this test, as they are into `pvla`.
use pvla_motion_planner as _;
use pvla_openpi as _;
use pvla_widowx_sim as _;

use pvla_contracts::Pipeline;

const MUTANTS: usize = 10_000;
const FULLY_CHECKED: usize = 30;
const THROUGH_THE_BINARY: usize = 30;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The valid pipelines the corpus starts from: the main job made
/// self-contained (the model directory absolute) so that a mutant can live in
/// a temporary directory, and the text-head ablation, a child that `extends`
/// that base by absolute path (its mutants exercise inheritance).
fn seeds(dir: &Path) -> Vec<(&'static str, String)> {
    let model = repo().join("assets/bridge-model").canonicalize().unwrap();
    let read = |p: &str| std::fs::read_to_string(repo().join(p)).unwrap();
    let base = read("examples/bridge_widowx.toml")
        .replace("../assets/bridge-model", model.to_str().unwrap());
    let base_path = dir.join("base.toml");
    std::fs::write(&base_path, &base).unwrap();
    let child = read("examples/ablation/text_text.toml").replace(
        "\"../bridge_widowx.toml\"",
        &format!("{:?}", base_path.to_str().unwrap()),
    );
    vec![
        ("examples/bridge_widowx.toml", base),
        ("examples/ablation/text_text.toml", child),
    ]
}

/// SplitMix64: a fixed stream, so a failing mutant is reproduced by its index.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const PUNCTUATION: &[u8] = b"[]{}=\",.#'\n\\-+0123456789eE_ ";

/// One to three mutations of `text`; bytes, so the result need not be UTF-8.
fn mutate(text: &str, rng: &mut Rng) -> Vec<u8> {
    let mut bytes = text.as_bytes().to_vec();
    for _ in 0..1 + rng.below(3) {
        if bytes.is_empty() {
            // Nothing left to mutate: the empty file is a mutant of its own.
            break;
        }
        let lines: Vec<&[u8]> = bytes.split_inclusive(|&b| b == b'\n').collect();
        let mut out: Vec<u8> = Vec::with_capacity(bytes.len() + 64);
        match rng.below(7) {
            0 => {
                out = bytes.clone();
                let at = rng.below(out.len());
                out[at] = rng.next() as u8;
            }
            1 => out = bytes[..rng.below(bytes.len())].to_vec(),
            2 => {
                let drop = rng.below(lines.len());
                for (i, l) in lines.iter().enumerate() {
                    if i != drop {
                        out.extend_from_slice(l);
                    }
                }
            }
            3 => {
                let (a, b) = (rng.below(lines.len()), rng.below(lines.len()));
                let mut l = lines.clone();
                l.swap(a, b);
                out = l.concat();
            }
            4 => {
                let dup = rng.below(lines.len());
                for (i, l) in lines.iter().enumerate() {
                    out.extend_from_slice(l);
                    if i == dup {
                        out.extend_from_slice(l);
                    }
                }
            }
            5 => {
                // A whole table again, header and keys, at the end.
                let headers: Vec<usize> = (0..lines.len())
                    .filter(|&i| lines[i].first() == Some(&b'['))
                    .collect();
                out = bytes.clone();
                if !headers.is_empty() {
                    let start = headers[rng.below(headers.len())];
                    let end = (start + 1..lines.len())
                        .find(|&i| lines[i].first() == Some(&b'['))
                        .unwrap_or(lines.len());
                    out.push(b'\n');
                    out.extend(lines[start..end].concat());
                }
            }
            _ => {
                out = bytes.clone();
                let at = rng.below(out.len() + 1);
                let c = PUNCTUATION[rng.below(PUNCTUATION.len())];
                out.insert(at, c);
            }
        }
        bytes = out;
    }
    bytes
}

/// What `pvla check` does in process, the opening of model, world and
/// executor only when `open` says so: `Ok(Some(valid))` for a pipeline that
/// loaded, `Ok(None)` for a refused file, or `Err` with the message of a panic
/// (an empty refusal counts as one).
fn check(path: &Path, open: bool) -> Result<Option<bool>, String> {
    catch_unwind(AssertUnwindSafe(|| match Pipeline::load(path) {
        Ok(pipeline) => Some(!open || pvla_runner::check_pipeline(&pipeline).is_ok()),
        Err(e) => {
            assert!(!e.to_string().trim().is_empty(), "an empty refusal");
            None
        }
    }))
    .map_err(|panic| {
        panic
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default()
    })
}

#[test]
fn ten_thousand_mutated_pipelines_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let seeds = seeds(dir.path());
    for (name, text) in &seeds {
        let path = dir.path().join("seed.toml");
        std::fs::write(&path, text).unwrap();
        assert_eq!(
            check(&path, true),
            Ok(Some(true)),
            "{name} is valid before mutation"
        );
    }
    // Panics are caught and counted; keep the default hook from printing
    // ten thousand backtraces if something goes wrong.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut rng = Rng(0x5eed_0017);
    let (mut loaded, mut opened, mut refused) = (0usize, 0usize, 0usize);
    let mut panics = Vec::new();
    for i in 0..MUTANTS {
        let (name, text) = &seeds[i % seeds.len()];
        let mutant = mutate(text, &mut rng);
        let path = dir.path().join("mutant.toml");
        std::fs::write(&path, &mutant).unwrap();
        match check(&path, opened < FULLY_CHECKED) {
            Ok(Some(_)) => {
                loaded += 1;
                opened = (opened + 1).min(FULLY_CHECKED);
            }
            Ok(None) => refused += 1,
            Err(why) => panics.push(format!(
                "mutant {i} of {name}: {why}\n{}",
                String::from_utf8_lossy(&mutant)
            )),
        }
    }
    std::panic::set_hook(hook);
    assert!(
        panics.is_empty(),
        "{} of {MUTANTS} mutants panicked; the first:\n{}",
        panics.len(),
        panics[0]
    );
    // The corpus exercises both paths, or it tests nothing.
    assert!(
        refused > MUTANTS / 4 && loaded > MUTANTS / 20 && opened == FULLY_CHECKED,
        "{loaded} loaded ({opened} opened), {refused} refused"
    );
    println!(
        "{MUTANTS} mutants: {loaded} loaded ({opened} of them opened as pvla run would), \
         {refused} refused, none panicked"
    );
}

#[test]
fn mutated_pipelines_through_pvla_check_end_with_0_or_1() {
    let dir = tempfile::tempdir().unwrap();
    let seeds = seeds(dir.path());
    let mut rng = Rng(0xc11_0017);
    for i in 0..THROUGH_THE_BINARY {
        let (name, text) = &seeds[i % seeds.len()];
        let mutant = mutate(text, &mut rng);
        let path = dir.path().join(format!("mutant_{i}.toml"));
        std::fs::write(&path, &mutant).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_pvla"))
            .arg("check")
            .arg(&path)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            matches!(out.status.code(), Some(0 | 1)) && !stderr.contains("panicked"),
            "mutant {i} of {name}: {:?}\n{stderr}\n{}",
            out.status,
            String::from_utf8_lossy(&mutant)
        );
        if out.status.code() == Some(1) {
            assert!(
                !stderr.trim().is_empty(),
                "mutant {i}: refused without a message"
            );
        }
    }
}
