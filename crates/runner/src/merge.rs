//! `pvla merge`: the shards of one run (`pvla run --shard I/N`, each in its
//! own directory, on whatever machines a cluster scheduler gave them)
//! joined into one run directory, summary and table, as if the run had
//! been serial.
//!
//! Nothing is guessed: the shards must be `0/N` to `N-1/N` of one pipeline
//! (the same fingerprint) and one plan, each once, each complete; a
//! missing, repeated or unfinished shard, an episode recorded twice or
//! outside its slice, is an error naming the directory. The shards' own
//! directories are only read.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::plan::{EpisodePlan, PlannedEpisode, Shard};
use crate::record::{EpisodeLog, EpisodeRecord, RunIdentity, short};
use crate::summary::Summary;
use crate::{Result, RunnerError};

/// One shard directory as read.
struct ShardDir {
    dir: PathBuf,
    identity: RunIdentity,
    shard: Shard,
    run_plan: Vec<PlannedEpisode>,
    summary: Summary,
    records: Vec<EpisodeRecord>,
}

fn refuse(dir: &Path, message: impl Into<String>) -> RunnerError {
    RunnerError::Merge {
        dir: dir.to_path_buf(),
        message: message.into(),
    }
}

impl ShardDir {
    fn read(dir: &Path) -> Result<ShardDir> {
        let identity_path = dir.join("run.json");
        let text = std::fs::read_to_string(&identity_path).map_err(|e| {
            refuse(
                dir,
                format!("no run here ({}: {e})", identity_path.display()),
            )
        })?;
        let identity: RunIdentity = serde_json::from_str(&text)
            .map_err(|e| RunnerError::io(&identity_path, format!("not a run identity: {e}")))?;
        let Some(of) = identity.shard.clone() else {
            return Err(refuse(
                dir,
                "it holds a whole run, not a shard (`pvla run --shard I/N` writes shards)",
            ));
        };
        let records = EpisodeLog::read(&dir.join("episodes.jsonl"), &identity.plan)?;
        if records.len() < identity.plan.len() {
            return Err(refuse(
                dir,
                format!(
                    "shard {} recorded {} of its {} episodes: finish it with `pvla run {} --shard {} --out {} --resume`",
                    of.shard,
                    records.len(),
                    identity.plan.len(),
                    identity.pipeline.display(),
                    of.shard,
                    dir.display()
                ),
            ));
        }
        let summary_path = dir.join("summary.json");
        let text = std::fs::read_to_string(&summary_path)
            .map_err(|e| RunnerError::io(&summary_path, e))?;
        let summary: Summary = serde_json::from_str(&text)
            .map_err(|e| RunnerError::io(&summary_path, format!("not a run summary: {e}")))?;
        Ok(ShardDir {
            dir: dir.to_path_buf(),
            shard: of.shard,
            run_plan: of.run_plan,
            identity,
            summary,
            records,
        })
    }
}

/// Join the shard directories `dirs` into `out` (`episodes.jsonl`,
/// `run.json` and `summary.json` of the whole run; `out` must not hold a
/// run yet) and return the whole run's summary.
pub fn merge_shards(dirs: &[PathBuf], out: &Path) -> Result<Summary> {
    let Some((first_dir, _)) = dirs.split_first() else {
        return Err(RunnerError::Argument {
            argument: "DIR...".into(),
            message: "name the shard directories to merge".into(),
        });
    };
    if out.join("episodes.jsonl").exists() {
        return Err(refuse(
            out,
            "it already holds a run: merge into a new directory (--out)",
        ));
    }
    let shards = dirs
        .iter()
        .map(|d| ShardDir::read(d))
        .collect::<Result<Vec<_>>>()?;
    let first = &shards[0];
    let count = first.shard.count;
    for s in &shards[1..] {
        if s.identity.fingerprint != first.identity.fingerprint {
            return Err(refuse(
                &s.dir,
                format!(
                    "it is a shard of another pipeline: `{}` (fingerprint {}) where {} holds `{}` (fingerprint {})",
                    s.identity.pipeline.display(),
                    s.identity.fingerprint.as_deref().map_or("none", short),
                    first_dir.display(),
                    first.identity.pipeline.display(),
                    first.identity.fingerprint.as_deref().map_or("none", short),
                ),
            ));
        }
        if s.shard.count != count || s.run_plan != first.run_plan {
            return Err(refuse(
                &s.dir,
                format!(
                    "it is shard {} of a run of {} episodes; {} is shard {} of a run of {}: not one run",
                    s.shard,
                    s.run_plan.len(),
                    first_dir.display(),
                    first.shard,
                    first.run_plan.len()
                ),
            ));
        }
        if s.identity.targets != first.identity.targets || s.summary.setup != first.summary.setup {
            return Err(refuse(
                &s.dir,
                format!(
                    "its episodes ran with another world, executor, grasp or targets than {}'s",
                    first_dir.display()
                ),
            ));
        }
    }
    let mut by_index: BTreeMap<u32, &ShardDir> = BTreeMap::new();
    for s in &shards {
        if let Some(other) = by_index.insert(s.shard.index, s) {
            return Err(refuse(
                &s.dir,
                format!(
                    "shard {} is given twice: {} and {}",
                    s.shard,
                    other.dir.display(),
                    s.dir.display()
                ),
            ));
        }
    }
    let missing: Vec<String> = (0..count)
        .filter(|i| !by_index.contains_key(i))
        .map(|i| format!("{i}/{count}"))
        .collect();
    if !missing.is_empty() {
        return Err(refuse(
            first_dir,
            format!(
                "the run has {count} shards and {} missing: {}",
                if missing.len() == 1 {
                    "this one is"
                } else {
                    "these are"
                },
                missing.join(", ")
            ),
        ));
    }
    // Every episode once, from the shard whose slice it is.
    let mut found: BTreeMap<&PlannedEpisode, (&Path, &EpisodeRecord)> = BTreeMap::new();
    for s in &shards {
        let slice = s.shard.select(&s.run_plan);
        for r in &s.records {
            if !slice.contains(&r.episode) {
                return Err(refuse(
                    &s.dir,
                    format!(
                        "episode {} is not in shard {}'s slice",
                        r.episode.stem(),
                        s.shard
                    ),
                ));
            }
            if let Some((other, _)) = found.insert(&r.episode, (&s.dir, r)) {
                return Err(refuse(
                    &s.dir,
                    format!(
                        "episode {} is also recorded in {}",
                        r.episode.stem(),
                        other.display()
                    ),
                ));
            }
        }
    }
    let records: Vec<EpisodeRecord> = first
        .run_plan
        .iter()
        .map(|e| {
            found
                .get(e)
                .map(|(_, r)| (*r).clone())
                .ok_or_else(|| refuse(first_dir, format!("no shard recorded episode {}", e.stem())))
        })
        .collect::<Result<_>>()?;
    let plan = EpisodePlan {
        episodes: first.run_plan.clone(),
        seed: first.summary.seed,
    };
    let identity = RunIdentity {
        pipeline: first.identity.pipeline.clone(),
        plan: plan.episodes.clone(),
        targets: first.identity.targets.clone(),
        fingerprint: first.identity.fingerprint.clone(),
        shard: None,
    };
    let mut log = EpisodeLog::create(out, &identity)?;
    for r in &records {
        log.append(r)?;
    }
    let summary = Summary::new(
        first.summary.pipeline.clone(),
        first.summary.setup.clone(),
        first.summary.seed,
        &plan.tasks(),
        &records,
    );
    crate::run::write_summary(out, &summary)?;
    Ok(summary)
}
