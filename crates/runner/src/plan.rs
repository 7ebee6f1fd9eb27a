//! Which episodes a run visits.
//!
//! Canonical episodes are the executor's fixed layouts `0..N` of each task
//! (the 24 Bridge layouts for the WidowX sim). With a seed, every episode is
//! a randomized layout instead: episode `i` of task `t` asks the executor for
//! the layout drawn from [`layout_seed`]`(seed, t, i)`, so a run is
//! reproducible from its seed and two tasks never share a draw.

use pvla_contracts::EpisodeSpec;
use pvla_interface::MAX_JSON_SAFE_SEED;
use serde::{Deserialize, Serialize};

use crate::{Result, RunnerError};

/// Which episode indices of each task to run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EpisodeSelection {
    /// The first N.
    First(u32),
    /// These indices, ascending and without repeats.
    List(Vec<u32>),
}

impl EpisodeSelection {
    /// `"N"` (the first N) or a comma list of indices and inclusive ranges,
    /// e.g. `"0,3,10-12"` (a single index is a one-element list: `"7,"` or
    /// `"7-7"`).
    pub fn parse(text: &str) -> Result<Self> {
        let bad = |message: String| RunnerError::Argument {
            argument: format!("--episodes `{text}`"),
            message,
        };
        let text = text.trim();
        if !text.contains([',', '-']) {
            let n: u32 = text
                .parse()
                .map_err(|_| bad("expected a count N or a list such as 0,3,10-12".into()))?;
            if n == 0 {
                return Err(bad("a run needs at least one episode".into()));
            }
            return Ok(EpisodeSelection::First(n));
        }
        let mut out = Vec::new();
        for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let index = |s: &str| {
                s.trim()
                    .parse::<u32>()
                    .map_err(|_| bad(format!("`{s}` is not an episode index")))
            };
            match part.split_once('-') {
                Some((a, b)) => {
                    let (a, b) = (index(a)?, index(b)?);
                    if a > b {
                        return Err(bad(format!("range `{part}` runs backwards")));
                    }
                    out.extend(a..=b);
                }
                None => out.push(index(part)?),
            }
        }
        if out.is_empty() {
            return Err(bad("the list names no episode".into()));
        }
        out.sort_unstable();
        out.dedup();
        Ok(EpisodeSelection::List(out))
    }

    fn indices(&self) -> Vec<u32> {
        match self {
            EpisodeSelection::First(n) => (0..*n).collect(),
            EpisodeSelection::List(v) => v.clone(),
        }
    }
}

/// One slice of a run, for the tasks of a cluster job array: episode `k` of
/// the plan (in plan order) is shard `k mod count`'s, so every shard gets
/// a share of every task and the slices are fixed by the plan alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl Shard {
    /// `"I/N"`: shard `I` of `N`, `0 <= I < N`.
    pub fn parse(text: &str) -> Result<Shard> {
        let bad = |message: String| RunnerError::Argument {
            argument: format!("--shard `{text}`"),
            message,
        };
        let (i, n) = text
            .trim()
            .split_once('/')
            .ok_or_else(|| bad("expected I/N, e.g. 0/4 (the first of four shards)".into()))?;
        let number = |s: &str, what: &str| {
            s.trim()
                .parse::<u32>()
                .map_err(|_| bad(format!("{what} `{s}` is not a whole number")))
        };
        let (index, count) = (number(i, "index")?, number(n, "count")?);
        if count == 0 {
            return Err(bad("a run has at least one shard".into()));
        }
        if index >= count {
            return Err(bad(format!(
                "the index counts from 0, so shards of {count} are 0/{count} to {}/{count}",
                count - 1
            )));
        }
        Ok(Shard { index, count })
    }

    /// This shard's episodes of `plan`, in plan order.
    pub fn select(&self, plan: &[PlannedEpisode]) -> Vec<PlannedEpisode> {
        plan.iter()
            .enumerate()
            .filter(|(k, _)| *k as u64 % u64::from(self.count) == u64::from(self.index))
            .map(|(_, e)| e.clone())
            .collect()
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// One episode to run.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct PlannedEpisode {
    pub task: String,
    /// Index within the task (the canonical layout, or the randomized draw).
    pub episode: u32,
    /// The executor's layout seed for a randomized episode.
    #[serde(default)]
    pub seed: Option<u64>,
}

impl PlannedEpisode {
    /// What the executor's `reset` is asked for.
    pub fn spec(&self) -> EpisodeSpec {
        EpisodeSpec {
            task: self.task.clone(),
            episode: self.episode,
            seed: self.seed,
        }
    }

    /// A short name for files: `spoon_on_towel_007` (canonical) or
    /// `spoon_on_towel_r007` (randomized).
    pub fn stem(&self) -> String {
        match self.seed {
            None => format!("{}_{:03}", self.task, self.episode),
            Some(_) => format!("{}_r{:03}", self.task, self.episode),
        }
    }
}

/// Every episode of a run, task by task.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodePlan {
    pub episodes: Vec<PlannedEpisode>,
    /// The randomization seed (`None`: canonical layouts).
    pub seed: Option<u64>,
}

impl EpisodePlan {
    pub fn new(tasks: &[String], selection: &EpisodeSelection, seed: Option<u64>) -> Result<Self> {
        if tasks.is_empty() {
            return Err(RunnerError::Argument {
                argument: "--tasks".into(),
                message: "a run needs at least one task".into(),
            });
        }
        let mut episodes = Vec::new();
        for task in tasks {
            for episode in selection.indices() {
                episodes.push(PlannedEpisode {
                    task: task.clone(),
                    episode,
                    seed: seed.map(|s| layout_seed(s, task, episode)),
                });
            }
        }
        Ok(EpisodePlan { episodes, seed })
    }

    /// The tasks in plan order, each once.
    pub fn tasks(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for e in &self.episodes {
            if !out.contains(&e.task) {
                out.push(e.task.clone());
            }
        }
        out
    }
}

/// The executor's layout seed for episode `episode` of `task` in a run seeded
/// with `seed`: SplitMix64 over the run seed, the task key's FNV-1a hash and
/// the index, cut to 53 bits ([`MAX_JSON_SAFE_SEED`]) so that the seed in a
/// record is exact for JSON readers that parse numbers as doubles.
pub fn layout_seed(seed: u64, task: &str, episode: u32) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in task.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    splitmix(splitmix(seed ^ h) ^ u64::from(episode)) & MAX_JSON_SAFE_SEED
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_slice_the_plan_round_robin() {
        assert_eq!(Shard::parse(" 2/5 ").unwrap(), Shard { index: 2, count: 5 });
        for bad in ["5/5", "0/0", "-1/3", "1", "a/b", "1/2/3"] {
            let message = Shard::parse(bad).unwrap_err().to_string();
            assert!(message.contains(&format!("--shard `{bad}`")), "{message}");
        }
        let plan = EpisodePlan::new(
            &["a".to_string(), "b".to_string()],
            &EpisodeSelection::First(5),
            None,
        )
        .unwrap()
        .episodes;
        let slices: Vec<Vec<PlannedEpisode>> = (0..3)
            .map(|index| Shard { index, count: 3 }.select(&plan))
            .collect();
        assert_eq!(slices.iter().map(Vec::len).collect::<Vec<_>>(), [4, 3, 3]);
        // Together the whole plan, each episode once; every slice holds
        // episodes of both tasks.
        let mut all: Vec<PlannedEpisode> = slices.concat();
        all.sort();
        let mut expected = plan.clone();
        expected.sort();
        assert_eq!(all, expected);
        assert!(
            slices
                .iter()
                .all(|s| s.iter().any(|e| e.task == "a") && s.iter().any(|e| e.task == "b"))
        );
        assert_eq!(Shard { index: 0, count: 1 }.select(&plan), plan);
    }

    #[test]
    fn selections_parse_counts_lists_and_ranges() {
        assert_eq!(
            EpisodeSelection::parse("24").unwrap(),
            EpisodeSelection::First(24)
        );
        assert_eq!(
            EpisodeSelection::parse("5,0,3-4,4").unwrap(),
            EpisodeSelection::List(vec![0, 3, 4, 5])
        );
        assert_eq!(
            EpisodeSelection::parse("7,").unwrap(),
            EpisodeSelection::List(vec![7])
        );
        for bad in ["0", "x", "3-1", ",", "2-a"] {
            let e = EpisodeSelection::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad), "{bad}: {e}");
        }
    }

    #[test]
    fn randomized_plans_are_reproducible_and_distinct() {
        let tasks = vec!["a".to_string(), "b".to_string()];
        let sel = EpisodeSelection::First(3);
        let p1 = EpisodePlan::new(&tasks, &sel, Some(9)).unwrap();
        let p2 = EpisodePlan::new(&tasks, &sel, Some(9)).unwrap();
        assert_eq!(p1, p2);
        let seeds: std::collections::BTreeSet<_> =
            p1.episodes.iter().map(|e| e.seed.unwrap()).collect();
        assert_eq!(seeds.len(), 6, "every episode has its own layout seed");
        assert!(
            seeds
                .iter()
                .all(|&s| s <= MAX_JSON_SAFE_SEED && s as f64 as u64 == s),
            "layout seeds survive a round trip through a double: {seeds:?}"
        );
        let other = EpisodePlan::new(&tasks, &sel, Some(10)).unwrap();
        assert_ne!(p1.episodes[0].seed, other.episodes[0].seed);
        let canonical = EpisodePlan::new(&tasks, &sel, None).unwrap();
        assert!(canonical.episodes.iter().all(|e| e.seed.is_none()));
        assert_eq!(canonical.tasks(), tasks);
    }
}
