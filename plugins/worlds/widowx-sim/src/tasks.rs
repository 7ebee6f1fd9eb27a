//! The four SimplerEnv Bridge tasks: instructions, step limits, success
//! thresholds and their 24 canonical episode layouts, plus randomized layouts.
//!
//! # Frames
//! SimplerEnv gives object positions in its world frame, where the WidowX
//! base stands at (0.147, 0.028, 0.870) turned half a turn about z (its
//! quaternion wxyz is [0, 0, 0, 1]): the arm faces world -x, and the camera,
//! mounted on `base_link`, looks along base +x. This crate works in
//! `base_link`, so a world point p maps to
//! `R_z(pi)^T (p - base) = (0.147 - p_x, 0.028 - p_y, p_z - 0.870)` and a world
//! yaw `psi` becomes `psi - pi`. The layout centre (-0.16, 0) of the spoon and
//! carrot tasks lands at (0.307, 0.028), 31 cm in front of the base, where the
//! camera and the initial gripper point. The table top is at z = 0 in
//! `base_link` (the base is mounted on it).

use std::f64::consts::{FRAC_PI_2, PI};

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};

use crate::SimError;
use crate::objects::{DISTRACTORS, ObjectKind, ObjectModel};

/// SimplerEnv's WidowX base position in its world frame.
pub const SIMPLER_BASE_IN_WORLD: [f64; 3] = [0.147, 0.028, 0.870];
/// Control rate of the Bridge tasks.
pub const CONTROL_HZ: f64 = 5.0;
/// Physics rate.
pub const PHYSICS_HZ: f64 = 500.0;
/// Canonical episodes per task.
pub const EPISODES_PER_TASK: u32 = 24;

/// `base_link` xy of a SimplerEnv world xy.
pub fn robot_xy_from_simpler_world(world: [f64; 2]) -> [f64; 2] {
    [
        SIMPLER_BASE_IN_WORLD[0] - world[0],
        SIMPLER_BASE_IN_WORLD[1] - world[1],
    ]
}

/// `base_link` yaw of a SimplerEnv world yaw.
pub fn robot_yaw_from_simpler_world(yaw: f64) -> f64 {
    wrap_angle(yaw - PI)
}

fn wrap_angle(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

/// One of the Bridge tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Task {
    SpoonOnTowel,
    CarrotOnPlate,
    StackCube,
    EggplantInBasket,
}

impl Task {
    pub const ALL: [Task; 4] = [
        Task::SpoonOnTowel,
        Task::CarrotOnPlate,
        Task::StackCube,
        Task::EggplantInBasket,
    ];

    /// The task key, e.g. `"carrot_on_plate"`.
    pub fn key(self) -> &'static str {
        match self {
            Task::SpoonOnTowel => "spoon_on_towel",
            Task::CarrotOnPlate => "carrot_on_plate",
            Task::StackCube => "stack_cube",
            Task::EggplantInBasket => "eggplant_in_basket",
        }
    }

    /// The task from its key.
    pub fn from_key(key: &str) -> Result<Task, SimError> {
        Task::ALL
            .into_iter()
            .find(|t| t.key() == key)
            .ok_or_else(|| SimError::UnknownTask {
                task: key.to_string(),
                known: Task::ALL.map(Task::key).join(", "),
            })
    }

    /// SimplerEnv's instruction.
    pub fn instruction(self) -> &'static str {
        match self {
            Task::SpoonOnTowel => "put the spoon on the towel",
            Task::CarrotOnPlate => "put carrot on plate",
            Task::StackCube => "stack the green block on the yellow block",
            Task::EggplantInBasket => "put eggplant into yellow basket",
        }
    }

    pub fn source(self) -> ObjectKind {
        match self {
            Task::SpoonOnTowel => ObjectKind::Spoon,
            Task::CarrotOnPlate => ObjectKind::Carrot,
            Task::StackCube => ObjectKind::GreenCube,
            Task::EggplantInBasket => ObjectKind::Eggplant,
        }
    }

    pub fn goal(self) -> ObjectKind {
        match self {
            Task::SpoonOnTowel => ObjectKind::Towel,
            Task::CarrotOnPlate => ObjectKind::Plate,
            Task::StackCube => ObjectKind::YellowCube,
            Task::EggplantInBasket => ObjectKind::YellowBasket,
        }
    }

    /// The task as an assignment, in SimplerEnv's words.
    pub fn assignment(self) -> Assignment {
        Assignment {
            source: self.source(),
            goal: self.goal(),
            instruction: self.instruction().into(),
        }
    }

    /// The canonical layout of episode `episode` (0..24).
    pub fn canonical_layout(self, episode: u32) -> Result<Layout, SimError> {
        if episode >= EPISODES_PER_TASK {
            return Err(SimError::EpisodeOutOfRange {
                task: self.key().to_string(),
                episode,
                count: EPISODES_PER_TASK,
            });
        }
        let e = episode as usize;
        Ok(match self {
            Task::SpoonOnTowel | Task::CarrotOnPlate => {
                // 12 ordered pairs of distinct grid corners x 2 source yaws:
                // episodes 0..12 use the first orientation, 12..24 the second.
                let (pair, orientation) = (e % 12, e / 12);
                let (src, tgt) = corner_pair(pair, [-0.16, 0.0], 0.075);
                let world_yaw = match (self, orientation) {
                    (Task::SpoonOnTowel, 0) => 0.0,
                    (Task::SpoonOnTowel, _) => FRAC_PI_2,
                    (_, 0) => PI,
                    (_, _) => -FRAC_PI_2,
                };
                Layout {
                    source: Placement::world(src, world_yaw),
                    goal: Placement::world(tgt, 0.0),
                    distractors: vec![],
                }
            }
            Task::StackCube => {
                // 12 ordered corner pairs on two grid sizes (half edges 5 and 10 cm).
                let (pair, size) = (e % 12, e / 12);
                let half = [0.05, 0.1][size];
                let (src, tgt) = corner_pair(pair, [-0.16, 0.0], half);
                Layout {
                    source: Placement::world(src, 0.0),
                    goal: Placement::world(tgt, 0.0),
                    distractors: vec![],
                }
            }
            Task::EggplantInBasket => {
                // 8 eggplant positions (a 4 x 2 grid to the left of the
                // basket) x 3 yaws; the basket stays put, as in the sink scene.
                let (position, yaw) = (e % 8, e / 8);
                let xy = [
                    0.25 + 0.045 * (position % 4) as f64,
                    0.075 + 0.05 * (position / 4) as f64,
                ];
                Layout {
                    source: Placement {
                        xy,
                        yaw: [0.0, PI / 3.0, 2.0 * PI / 3.0][yaw],
                    },
                    goal: Placement {
                        xy: EGGPLANT_BASKET_XY,
                        yaw: 0.0,
                    },
                    distractors: vec![],
                }
            }
        })
    }
}

/// What one episode asks: move `source` onto or into `goal`, in the words of
/// `instruction`. A canonical task is one (in SimplerEnv's words); the
/// instructed suite names other pairs of the same objects. The success
/// thresholds and the step limit follow the goal, as SimplerEnv's do for its
/// four tasks: the basket's looser z gap and longer limit, the plate's and
/// the cube's rule that the source touch nothing else.
#[derive(Debug, Clone, PartialEq)]
pub struct Assignment {
    pub source: ObjectKind,
    pub goal: ObjectKind,
    pub instruction: String,
}

impl Assignment {
    /// Control steps (at 5 Hz) before the episode ends.
    pub fn max_steps(&self) -> u32 {
        match self.goal {
            ObjectKind::YellowBasket => 120,
            _ => 60,
        }
    }

    /// Upper bound of the z gap between source and target (REFERENCE.md section 2).
    pub fn z_threshold(&self) -> f64 {
        match self.goal {
            ObjectKind::YellowBasket => 0.06,
            _ => 0.02,
        }
    }

    /// Whether the source must touch nothing but the target or the robot.
    pub fn requires_exclusive_contact(&self) -> bool {
        matches!(self.goal, ObjectKind::Plate | ObjectKind::YellowCube)
    }

    /// Smallest source-goal centre distance that keeps the two apart.
    fn layout_clearance(&self) -> f64 {
        pair_clearance(self.source, self.goal)
    }

    /// A random layout in the workspace: source and goal apart, and up to
    /// `max_distractors` distractors clear of both.
    pub fn random_layout(&self, rng: &mut impl Rng, max_distractors: usize) -> Layout {
        let region = |rng: &mut dyn rand::RngCore| {
            [rng.random_range(0.22..0.40), rng.random_range(-0.08..0.13)]
        };
        let clearance = self.layout_clearance();
        let (source, goal) = loop {
            let s = region(rng);
            let g = region(rng);
            if dist(s, g) >= clearance {
                break (
                    Placement {
                        xy: s,
                        yaw: rng.random_range(-PI..PI),
                    },
                    Placement {
                        xy: g,
                        yaw: layout_yaw(self.goal, rng),
                    },
                );
            }
        };
        let n = rng.random_range(0..=max_distractors);
        let mut distractors: Vec<(ObjectKind, Placement)> = Vec::with_capacity(n);
        let mut attempts = 0;
        while distractors.len() < n && attempts < 200 {
            attempts += 1;
            let xy = [rng.random_range(0.16..0.46), rng.random_range(-0.16..0.22)];
            let clear_of_task = dist(xy, source.xy) > 0.11 && dist(xy, goal.xy) > 0.13;
            let clear_of_others = distractors.iter().all(|(_, p)| dist(p.xy, xy) > 0.08);
            // Keep the corridor between source and goal free so the scripted
            // episode that labels the trace cannot be blocked.
            let off_path = segment_distance(xy, source.xy, goal.xy) > 0.08;
            if clear_of_task && clear_of_others && off_path {
                let kind = ObjectKind::Distractor(rng.random_range(0..DISTRACTORS.len()));
                distractors.push((
                    kind,
                    Placement {
                        xy,
                        yaw: rng.random_range(-PI..PI),
                    },
                ));
            }
        }
        Layout {
            source,
            goal,
            distractors,
        }
    }

    /// A scene where the words decide: this source and goal with one or two
    /// other sources and one other receptacle (4 or 5 candidates). Every
    /// candidate is placed by the same rule, in a random order: one region
    /// (0.19 to 0.43 m ahead of the base, -0.13 to 0.19 m across: the arm
    /// reaches a candidate anywhere in it, measured with `pvla sim oracle
    /// --task instructed`), one yaw rule per kind (the cube and the basket
    /// near camera-facing, the rest free), and one spacing rule for every
    /// pair of objects (a source and a receptacle keep the clearance their
    /// task would, two of a role their radii apart). The scene then holds
    /// several pairs a task could name, placed alike, so nothing in the
    /// image tells the named one from the others: only the instruction does.
    pub fn instructed_layout(&self, rng: &mut impl Rng) -> Layout {
        let mut others_source: Vec<ObjectKind> =
            SOURCES.into_iter().filter(|k| *k != self.source).collect();
        let mut others_goal: Vec<ObjectKind> =
            GOALS.into_iter().filter(|k| *k != self.goal).collect();
        others_source.shuffle(rng);
        others_goal.shuffle(rng);
        let n_sources = rng.random_range(1..=2);
        // The named source and goal first, then the others.
        let kinds: Vec<ObjectKind> = [self.source, self.goal]
            .into_iter()
            .chain(others_goal[..1].iter().copied())
            .chain(others_source[..n_sources].iter().copied())
            .collect();
        let radius = |kind: ObjectKind| {
            let h = ObjectModel::of(kind).half_extents();
            h.x.hypot(h.y)
        };
        let spacing =
            |a: ObjectKind, b: ObjectKind| match (SOURCES.contains(&a), SOURCES.contains(&b)) {
                (true, false) => pair_clearance(a, b),
                (false, true) => pair_clearance(b, a),
                _ => radius(a) + radius(b) + 0.01,
            };
        'layout: loop {
            let mut order: Vec<usize> = (0..kinds.len()).collect();
            order.shuffle(rng);
            let mut placed: Vec<Option<Placement>> = vec![None; kinds.len()];
            for &i in &order {
                let spot = (0..200).find_map(|_| {
                    let xy = [rng.random_range(0.19..0.43), rng.random_range(-0.13..0.19)];
                    let clear = placed.iter().zip(&kinds).all(|(p, &other)| {
                        p.is_none_or(|p| dist(p.xy, xy) >= spacing(kinds[i], other))
                    });
                    clear.then_some(xy)
                });
                let Some(xy) = spot else { continue 'layout };
                placed[i] = Some(Placement {
                    xy,
                    yaw: layout_yaw(kinds[i], rng),
                });
            }
            let mut placed = placed.into_iter().flatten();
            if let (Some(source), Some(goal)) = (placed.next(), placed.next()) {
                return Layout {
                    source,
                    goal,
                    distractors: kinds[2..].iter().copied().zip(placed).collect(),
                };
            }
        }
    }
}

/// Smallest centre distance between a source and a goal that keeps the two
/// from overlapping: the larger of the two objects' task clearances (spoon,
/// carrot, towel, plate 16 cm; the cubes 8 cm; eggplant and basket 17 cm).
fn pair_clearance(source: ObjectKind, goal: ObjectKind) -> f64 {
    let clearance = |kind: ObjectKind| -> f64 {
        match kind {
            ObjectKind::GreenCube | ObjectKind::YellowCube => 0.08,
            ObjectKind::Eggplant | ObjectKind::YellowBasket => 0.17,
            _ => 0.16,
        }
    };
    clearance(source).max(clearance(goal))
}

/// The yaw a layout gives an object: the cube and the basket keep roughly the
/// camera-facing yaw of SimplerEnv's scenes; the rest turn freely.
fn layout_yaw(kind: ObjectKind, rng: &mut impl Rng) -> f64 {
    if matches!(kind, ObjectKind::YellowCube | ObjectKind::YellowBasket) {
        rng.random_range(-0.4..0.4)
    } else {
        rng.random_range(-PI..PI)
    }
}

/// The objects the tasks pick up, in [`Task::ALL`]'s order.
pub const SOURCES: [ObjectKind; 4] = [
    ObjectKind::Spoon,
    ObjectKind::Carrot,
    ObjectKind::GreenCube,
    ObjectKind::Eggplant,
];
/// The receptacles of the tasks, in [`Task::ALL`]'s order.
pub const GOALS: [ObjectKind; 4] = [
    ObjectKind::Towel,
    ObjectKind::Plate,
    ObjectKind::YellowCube,
    ObjectKind::YellowBasket,
];

/// Whether `source` can be put on (or into) `goal` so that SimplerEnv's
/// success check can pass: every source fits the towel; the plate takes all
/// but the eggplant (longer than the plate, its centre comes to rest off
/// it); only the green cube stacks on the yellow one, and only the eggplant
/// goes into the basket (the check wants the source's centre above the
/// target's, which a spoon, a carrot or a cube lying on the basket's floor
/// is not). Measured with `pvla sim oracle examples/bridge_widowx_instructed.toml`.
pub fn fits(source: ObjectKind, goal: ObjectKind) -> bool {
    match goal {
        ObjectKind::YellowCube => source == ObjectKind::GreenCube,
        ObjectKind::YellowBasket => source == ObjectKind::Eggplant,
        ObjectKind::Plate => source != ObjectKind::Eggplant,
        _ => true,
    }
}

/// The receptacles `source` fits, in [`GOALS`]' order.
pub fn goals_for(source: ObjectKind) -> Vec<ObjectKind> {
    GOALS.into_iter().filter(|g| fits(source, *g)).collect()
}

/// Which layouts a task key draws from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Suite {
    /// SimplerEnv's scenes: one candidate per role, so the image alone says
    /// what to pick and where to place it.
    Canonical,
    /// Scenes where the words decide: two or three sources and two
    /// receptacles, the instruction naming one of each (any receptacle the
    /// source fits, not only its SimplerEnv partner), so only the words say
    /// which pair is meant. Success needs the named pair.
    Instructed,
}

/// A task in a suite, as the world names it: `carrot_on_plate` (canonical)
/// or `instructed_carrot` (the instructed suite's episodes with the
/// carrot named as the source; the goal changes with the episode).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SuiteTask {
    /// In the instructed suite, the task whose source is named.
    pub task: Task,
    pub suite: Suite,
}

/// The key prefix of the instructed suite.
const INSTRUCTED_PREFIX: &str = "instructed_";

impl SuiteTask {
    /// Every task of every suite, canonical first.
    pub fn all() -> Vec<SuiteTask> {
        [Suite::Canonical, Suite::Instructed]
            .into_iter()
            .flat_map(|suite| {
                Task::ALL
                    .into_iter()
                    .map(move |task| SuiteTask { task, suite })
            })
            .collect()
    }

    pub fn key(self) -> String {
        match self.suite {
            Suite::Canonical => self.task.key().to_string(),
            Suite::Instructed => format!("{INSTRUCTED_PREFIX}{}", source_key(self.task.source())),
        }
    }

    pub fn from_key(key: &str) -> Result<SuiteTask, SimError> {
        SuiteTask::all()
            .into_iter()
            .find(|t| t.key() == key)
            .ok_or_else(|| SimError::UnknownTask {
                task: key.to_string(),
                known: SuiteTask::all()
                    .into_iter()
                    .map(SuiteTask::key)
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// What episode `episode` (0..24) asks and where everything starts, or
    /// the draw from `seed`. A canonical task asks its own pair in
    /// SimplerEnv's words. An instructed episode names the task's source and
    /// a receptacle it fits (the fixed episodes cycle through them, a seed
    /// draws one) in the canonical descriptions; its 24 fixed episodes are
    /// draws from seeds of their own, per task and index.
    pub fn episode(
        self,
        episode: u32,
        seed: Option<u64>,
    ) -> Result<(Assignment, Layout), SimError> {
        let rng = |seed: u64| rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let canonical = self.task.assignment();
        match (self.suite, seed) {
            (Suite::Canonical, Some(seed)) => {
                let layout = canonical.random_layout(&mut rng(seed), 0);
                Ok((canonical, layout))
            }
            (Suite::Canonical, None) => Ok((canonical, self.task.canonical_layout(episode)?)),
            (Suite::Instructed, _) => {
                if seed.is_none() && episode >= EPISODES_PER_TASK {
                    return Err(SimError::EpisodeOutOfRange {
                        task: self.key(),
                        episode,
                        count: EPISODES_PER_TASK,
                    });
                }
                let index = Task::ALL.iter().position(|t| *t == self.task).unwrap_or(0) as u64;
                let mut rng =
                    rng(seed.unwrap_or(INSTRUCTED_SEEDS + 1000 * index + u64::from(episode)));
                let goals = goals_for(self.task.source());
                let goal = match seed {
                    Some(_) => goals[rng.random_range(0..goals.len())],
                    None => goals[episode as usize % goals.len()],
                };
                let assignment = instructed(self.task.source(), goal);
                let layout = assignment.instructed_layout(&mut rng);
                Ok((assignment, layout))
            }
        }
    }
}

/// `source` onto `goal`, in the objects' canonical descriptions and the verb
/// the goal takes ([`crate::language::instruction`]).
pub fn instructed(source: ObjectKind, goal: ObjectKind) -> Assignment {
    Assignment {
        source,
        goal,
        instruction: crate::language::instruction(
            goal,
            &ObjectModel::of(source).description,
            &ObjectModel::of(goal).description,
        ),
    }
}

/// An object's key in task names: its description without the article
/// (`green_block`).
fn source_key(kind: ObjectKind) -> String {
    crate::episode::object_key(&ObjectModel::of(kind))
}

/// Base of the instructed suite's fixed episode seeds (not a run seed:
/// `pvla run --seed` draws its own).
const INSTRUCTED_SEEDS: u64 = 0x1257_0000;

/// Where the basket stands in the eggplant task (robot frame).
pub const EGGPLANT_BASKET_XY: [f64; 2] = [0.31, -0.07];

/// An object's place on the table: robot-frame xy and yaw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    pub xy: [f64; 2],
    pub yaw: f64,
}

impl Placement {
    fn world(xy: [f64; 2], world_yaw: f64) -> Placement {
        Placement {
            xy: robot_xy_from_simpler_world(xy),
            yaw: robot_yaw_from_simpler_world(world_yaw),
        }
    }
}

/// Where everything starts in one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    pub source: Placement,
    pub goal: Placement,
    pub distractors: Vec<(ObjectKind, Placement)>,
}

/// SimplerEnv's grid: the 4 corners of a square of half edge `half` around
/// `centre` (world frame), and the 12 ordered pairs of distinct corners.
fn corner_pair(index: usize, centre: [f64; 2], half: f64) -> ([f64; 2], [f64; 2]) {
    let corners = [[-1.0, -1.0], [-1.0, 1.0], [1.0, -1.0], [1.0, 1.0]];
    let pairs: Vec<(usize, usize)> = (0..4)
        .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j)))
        .collect();
    let (i, j) = pairs[index];
    let at = |c: [f64; 2]| [centre[0] + c[0] * half, centre[1] + c[1] * half];
    (at(corners[i]), at(corners[j]))
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let ab = [b[0] - a[0], b[1] - a[1]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    dist(p, [a[0] + t * ab[0], a[1] + t * ab[1]])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Instructed scenes: the named source and a goal it fits among other
    /// sources and receptacles, each kind once, apart from one another; the
    /// 24 episodes of a source cycle through its goals (not only its
    /// SimplerEnv partner), are distinct, and the same on every call.
    #[test]
    fn instructed_episodes_name_one_pair_among_several() {
        let mut crossed = 0;
        for task in Task::ALL {
            let t = SuiteTask {
                task,
                suite: Suite::Instructed,
            };
            let episodes: Vec<(Assignment, Layout)> =
                (0..24).map(|e| t.episode(e, None).unwrap()).collect();
            assert_eq!(episodes[5], t.episode(5, None).unwrap(), "reproducible");
            let goals: Vec<ObjectKind> = episodes.iter().map(|(a, _)| a.goal).collect();
            assert_eq!(
                goals[..goals_for(task.source()).len()],
                goals_for(task.source())[..],
                "{}: every goal the source fits",
                t.key()
            );
            for (e, (assignment, layout)) in episodes.iter().enumerate() {
                assert_eq!(assignment.source, task.source());
                assert!(fits(assignment.source, assignment.goal));
                crossed += usize::from(assignment.goal != task.goal());
                assert!(
                    !episodes[..e].iter().any(|(_, l)| l == layout),
                    "{} episode {e} repeats",
                    t.key()
                );
                let mut kinds = vec![assignment.source, assignment.goal];
                kinds.extend(layout.distractors.iter().map(|(k, _)| *k));
                assert!((4..=5).contains(&kinds.len()), "{kinds:?}");
                let mut unique = kinds.clone();
                unique.sort_by_key(|k| format!("{k:?}"));
                unique.dedup();
                assert_eq!(unique.len(), kinds.len(), "a kind twice: {kinds:?}");
                // At least two candidates per role, all of them the tasks' objects.
                assert!(kinds.iter().filter(|k| SOURCES.contains(k)).count() >= 2);
                assert!(kinds.iter().filter(|k| GOALS.contains(k)).count() >= 2);
                assert!(
                    kinds
                        .iter()
                        .all(|k| SOURCES.contains(k) || GOALS.contains(k))
                );
                let xy: Vec<[f64; 2]> = [layout.source.xy, layout.goal.xy]
                    .into_iter()
                    .chain(layout.distractors.iter().map(|(_, p)| p.xy))
                    .collect();
                for i in 0..xy.len() {
                    for j in 0..i {
                        assert!(dist(xy[i], xy[j]) > 0.03, "{kinds:?} overlap at {xy:?}");
                    }
                }
            }
            assert!(t.episode(24, None).is_err());
            // A seed draws its own scene past the 24 fixed episodes.
            assert!(t.episode(24, Some(11)).is_ok());
        }
        // Half the episodes or more name a pair that is not a SimplerEnv task.
        assert!(crossed >= 96 / 2, "{crossed} crossed pairs of 96");
    }

    /// The thresholds follow the goal and give the canonical tasks
    /// SimplerEnv's own.
    #[test]
    fn canonical_assignments_keep_simpler_env_criteria() {
        let criteria = |t: Task| {
            let a = t.assignment();
            (
                a.max_steps(),
                a.z_threshold(),
                a.requires_exclusive_contact(),
            )
        };
        assert_eq!(criteria(Task::SpoonOnTowel), (60, 0.02, false));
        assert_eq!(criteria(Task::CarrotOnPlate), (60, 0.02, true));
        assert_eq!(criteria(Task::StackCube), (60, 0.02, true));
        assert_eq!(criteria(Task::EggplantInBasket), (120, 0.06, false));
        assert_eq!(
            instructed(ObjectKind::Carrot, ObjectKind::Towel).instruction,
            "put the carrot on the towel"
        );
        assert_eq!(
            instructed(ObjectKind::GreenCube, ObjectKind::YellowCube).instruction,
            Task::StackCube.instruction()
        );
        assert!(!fits(ObjectKind::Eggplant, ObjectKind::YellowCube));
        assert!(!fits(ObjectKind::Spoon, ObjectKind::YellowBasket));
        // Every source has its SimplerEnv goal and another.
        for task in Task::ALL {
            let goals = goals_for(task.source());
            assert!(
                goals.contains(&task.goal()) && goals.len() >= 2,
                "{goals:?}"
            );
        }
    }

    #[test]
    fn suite_task_keys_round_trip_and_unknown_ones_list_both_suites() {
        for t in SuiteTask::all() {
            assert_eq!(SuiteTask::from_key(&t.key()).unwrap(), t);
        }
        assert_eq!(SuiteTask::all().len(), 8);
        let err = SuiteTask::from_key("instructed_spoon_on_towel")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("instructed_green_block") && err.contains("stack_cube"),
            "{err}"
        );
    }

    #[test]
    fn simpler_layout_centre_is_in_front_of_the_robot() {
        let c = robot_xy_from_simpler_world([-0.16, 0.0]);
        assert!((c[0] - 0.307).abs() < 1e-12 && (c[1] - 0.028).abs() < 1e-12);
        assert!((robot_yaw_from_simpler_world(PI)).abs() < 1e-12);
    }

    /// Every task has 24 distinct layouts and refuses episode 24.
    #[test]
    fn twenty_four_distinct_layouts() {
        for task in Task::ALL {
            let layouts: Vec<Layout> = (0..24).map(|e| task.canonical_layout(e).unwrap()).collect();
            for i in 0..24 {
                for j in 0..i {
                    assert_ne!(
                        layouts[i],
                        layouts[j],
                        "{} episodes {i} and {j}",
                        task.key()
                    );
                }
                let l = &layouts[i];
                assert!(
                    dist(l.source.xy, l.goal.xy) > 0.09,
                    "{} episode {i}",
                    task.key()
                );
            }
            let err = task.canonical_layout(24).unwrap_err().to_string();
            assert!(err.contains("24"), "{err}");
        }
    }

    #[test]
    fn task_keys_round_trip_and_unknown_is_named() {
        for task in Task::ALL {
            assert_eq!(Task::from_key(task.key()).unwrap(), task);
        }
        let err = Task::from_key("fold_towel").unwrap_err().to_string();
        assert!(
            err.contains("fold_towel") && err.contains("stack_cube"),
            "{err}"
        );
    }

    #[test]
    fn random_layouts_are_seeded() {
        let a = Task::CarrotOnPlate
            .assignment()
            .random_layout(&mut rand_chacha::ChaCha8Rng::seed_from_u64(3), 3);
        let b = Task::CarrotOnPlate
            .assignment()
            .random_layout(&mut rand_chacha::ChaCha8Rng::seed_from_u64(3), 3);
        assert_eq!(a, b);
        assert!(dist(a.source.xy, a.goal.xy) >= 0.16);
    }
}
