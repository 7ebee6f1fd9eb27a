//! Labelled training scenes for the heads, written in the data set's one
//! schema ([`pvla_dataset`]: manifest.json, samples.jsonl, rgb/, depth/,
//! masks/), the one training reads.
//!
//! Each sample is a random layout of a task (cycling through the four tasks)
//! with up to three distractors and jittered lighting; a [`SceneMix`] makes a
//! fraction of them instructed scenes (the task's source and any receptacle
//! it fits, named among other sources and receptacles that are recorded as
//! candidate distractors, so only the words say which pair is meant; see
//! [`pvla_widowx_sim::tasks::Assignment::instructed_layout`]) and rewords a fraction of the instructions
//! (phrases unique in the scene: colour, noun, category; see
//! [`pvla_widowx_sim::language`]). The RGB image is
//! rendered at the camera's native 640x480 and area-resampled to the
//! requested size with [`RgbImage::resized_area`], the same resize a pipeline
//! applies to a live observation before the backbone sees it, so training and
//! run-time images match; depth and the label buffers are rendered at the
//! requested size directly (the scaled intrinsics put the small image's pixel
//! centres where the resample's areas are centred). Labels come from the
//! simulator: the instance and part buffers give the masks and boxes; the pick point is the grasp point on the
//! functional part (projected, then snapped to the nearest functional-part
//! pixel so it always lies on the mask); the place point is the goal's top
//! centre; the trace is the source object's centre over a scripted
//! (ground-truth) episode, projected and resampled to 8 points by arc length.
//! A layout whose scripted episode fails is redrawn, so every trace comes from
//! a successful episode. Sample `id` draws from ChaCha8 seeded by `seed` on
//! stream `id`, so a seed gives the same files however many threads make
//! them.

use std::path::Path;

use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use pvla_interface::RgbImage;

use pvla_dataset::{CandidateRole, Distractor, Manifest, RecordWriter, SampleFiles, SampleRecord};

pub use pvla_dataset::SceneMix;

use pvla_execution::{DriveLimits, World, drive};
use pvla_geometry::PosedCamera;
use pvla_interface::{CollisionSource, CollisionWorld, EpisodeSpec, SlotTarget};
use pvla_motion_planner::{MotionPlanner, PlannerConfig};
use pvla_widowx_sim::SimError;
use pvla_widowx_sim::camera::simpler_camera;
use pvla_widowx_sim::episode::{Episode, GOAL, SOURCE};
use pvla_widowx_sim::imaging;
use pvla_widowx_sim::language;
use pvla_widowx_sim::objects::ObjectKind;
use pvla_widowx_sim::oracle;
use pvla_widowx_sim::render::{Frame, Lighting};
use pvla_widowx_sim::tasks::{self, Suite, SuiteTask, Task};
use pvla_widowx_sim::world::{SimConfig, WidowXWorld};

/// Waypoints per trace.
pub const TRACE_POINTS: usize = 8;
/// Scripted episodes tried per sample before giving up.
const MAX_ATTEMPTS: usize = 20;
const MAX_DISTRACTORS: usize = 3;

/// One Bernoulli draw of `fraction`, taking nothing from `rng` when it is 0,
/// so the default mix draws the same scenes and images from a seed as the
/// generator did before the mix existed.
fn draw_fraction(fraction: f64, rng: &mut ChaCha8Rng) -> bool {
    fraction > 0.0 && rng.random_bool(fraction)
}

/// The role a distractor of this kind has in the other tasks' instructions.
fn candidate_role(kind: ObjectKind) -> Option<CandidateRole> {
    if Task::ALL.iter().any(|t| t.source() == kind) {
        Some(CandidateRole::Source)
    } else if Task::ALL.iter().any(|t| t.goal() == kind) {
        Some(CandidateRole::Goal)
    } else {
        None
    }
}

/// A rendered, labelled sample before it is written.
pub struct LabelledScene {
    pub sample: SampleRecord,
    /// At the requested size: depth and the label buffers.
    pub frame: Frame,
    /// The native render, area-resampled to the requested size.
    pub rgb: RgbImage,
    pub source_mask: Vec<bool>,
    pub part_mask: Vec<bool>,
    pub goal_mask: Vec<bool>,
}

fn bbox(mask: &[bool], width: u32, height: u32) -> Option<[f64; 4]> {
    let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
    for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
        let (x, y) = (i as u32 % width, i as u32 / width);
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    (x0 != u32::MAX).then(|| {
        let (w, h) = (f64::from(width - 1), f64::from(height - 1));
        [
            f64::from(x0) / w,
            f64::from(y0) / h,
            f64::from(x1) / w,
            f64::from(y1) / h,
        ]
    })
}

/// The mask pixel nearest the normalized point, as a normalized point.
fn snap_to_mask(point: [f64; 2], mask: &[bool], width: u32, height: u32) -> Option<[f64; 2]> {
    let (w, h) = (f64::from(width - 1), f64::from(height - 1));
    let (u, v) = (point[0] * w, point[1] * h);
    mask.iter()
        .enumerate()
        .filter(|(_, m)| **m)
        .map(|(i, _)| ((i as u32 % width) as f64, (i as u32 / width) as f64))
        .min_by(|a, b| {
            let da = (a.0 - u).powi(2) + (a.1 - v).powi(2);
            let db = (b.0 - u).powi(2) + (b.1 - v).powi(2);
            da.total_cmp(&db)
        })
        .map(|(x, y)| [x / w, y / h])
}

/// A label as the schema stores it (f32: normalized coordinates need no more).
fn narrow<const N: usize>(values: [f64; N]) -> [f32; N] {
    values.map(|v| v as f32)
}

/// Linear resampling of a polyline to `n` points equally spaced by arc length.
pub fn resample(points: &[[f64; 2]], n: usize) -> Vec<[f64; 2]> {
    if points.len() < 2 {
        return vec![points.first().copied().unwrap_or([0.0, 0.0]); n];
    }
    let mut cumulative = vec![0.0];
    for w in points.windows(2) {
        let d = ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt();
        cumulative.push(cumulative.last().expect("non-empty") + d);
    }
    let total = *cumulative.last().expect("non-empty");
    if total <= 0.0 {
        return vec![points[0]; n];
    }
    (0..n)
        .map(|k| {
            let s = total * k as f64 / (n - 1) as f64;
            let i = cumulative
                .partition_point(|&c| c <= s)
                .clamp(1, points.len() - 1);
            let (a, b) = (points[i - 1], points[i]);
            let span = cumulative[i] - cumulative[i - 1];
            let t = if span > 0.0 {
                ((s - cumulative[i - 1]) / span).clamp(0.0, 1.0)
            } else {
                0.0
            };
            [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]
        })
        .collect()
}

fn jittered_lighting(rng: &mut ChaCha8Rng) -> Lighting {
    let base = Lighting::default();
    Lighting {
        direction: DVec3::new(
            rng.random_range(-0.6..0.6),
            rng.random_range(-0.6..0.6),
            1.0,
        )
        .normalize(),
        ambient: base.ambient * rng.random_range(0.8..1.2),
        diffuse: base.diffuse * rng.random_range(0.8..1.2),
        noise: base.noise,
        background: base.background,
    }
}

/// The image-space labels of one rendered layout: the masks and boxes of
/// the source, its functional part and the goal, and the PICK and PLACE
/// points (pick snapped onto the functional part).
struct Labels {
    source_mask: Vec<bool>,
    part_mask: Vec<bool>,
    goal_mask: Vec<bool>,
    source_bbox: [f64; 4],
    part_bbox: [f64; 4],
    goal_bbox: [f64; 4],
    pick_point: [f64; 2],
    place_point: [f64; 2],
}

impl Labels {
    /// `None` when a labelled object or point is out of view.
    fn of(
        episode: &Episode,
        frame: &Frame,
        camera: &PosedCamera,
        targets: &oracle::OracleTargets,
    ) -> Option<Labels> {
        let (w, h) = (frame.width, frame.height);
        let source_id = Episode::instance_of(SOURCE);
        let goal_id = Episode::instance_of(GOAL);
        let functional = episode.world.objects[SOURCE].model.functional_part as u8;
        let source_mask = frame.mask(|i, _| i == source_id);
        let part_mask = frame.mask(|i, p| i == source_id && p == functional);
        let goal_mask = frame.mask(|i, _| i == goal_id);
        let source_bbox = bbox(&source_mask, w, h)?;
        let part_bbox = bbox(&part_mask, w, h)?;
        let goal_bbox = bbox(&goal_mask, w, h)?;
        let pick_projected = camera.project_normalized(targets.pick)?;
        let pick_point = snap_to_mask(pick_projected, &part_mask, w, h)?;
        let place_point = camera.project_normalized(targets.place)?;
        Some(Labels {
            source_mask,
            part_mask,
            goal_mask,
            source_bbox,
            part_bbox,
            goal_bbox,
            pick_point,
            place_point,
        })
    }
}

/// The scene's task (an instructed sample's source with a receptacle it
/// fits, drawn from `rng`) and its task key: the instructed suite's
/// (`instructed_spoon`) for an instructed sample, so per-task figures keep
/// the two apart.
fn task_assignment(
    task: Task,
    instructed: bool,
    rng: &mut ChaCha8Rng,
) -> (tasks::Assignment, String) {
    if instructed {
        let goals = tasks::goals_for(task.source());
        let goal = goals[rng.random_range(0..goals.len())];
        let key = SuiteTask {
            task,
            suite: Suite::Instructed,
        }
        .key();
        (tasks::instructed(task.source(), goal), key)
    } else {
        (task.assignment(), task.key().to_string())
    }
}

/// Every visible object past the source and the goal, with its kind.
fn visible_distractors(episode: &Episode, frame: &Frame) -> Vec<(Distractor, ObjectKind)> {
    (2..episode.world.objects.len())
        .filter_map(|index| {
            let mask = frame.mask(|i, _| i == Episode::instance_of(index));
            let b = bbox(&mask, frame.width, frame.height)?;
            let model = &episode.world.objects[index].model;
            let distractor = Distractor {
                description: model.description.clone(),
                bbox: narrow(b),
                role: candidate_role(model.kind),
                instruction: None,
            };
            Some((distractor, model.kind))
        })
        .collect()
}

/// Each candidate's counterfactual: the instruction naming it instead of
/// the source or the goal it could stand for.
fn counterfactuals(
    distractors: Vec<(Distractor, ObjectKind)>,
    goal_kind: ObjectKind,
    wording: &language::Wording,
) -> Vec<Distractor> {
    distractors
        .into_iter()
        .map(|(mut d, kind)| {
            d.instruction = d.role.map(|role| match role {
                CandidateRole::Source => {
                    language::instruction(goal_kind, &d.description, &wording.goal)
                }
                CandidateRole::Goal => language::instruction(kind, &wording.source, &d.description),
            });
            d
        })
        .collect()
}

/// The source's path through the finished scripted episode, in normalized
/// image coordinates, resampled to the trace's waypoints.
fn source_trace(sim: &WidowXWorld, camera: &PosedCamera) -> Vec<[f32; 2]> {
    let track: Vec<[f64; 2]> = sim
        .episode()
        .expect("run keeps the episode")
        .source_track()
        .iter()
        .filter_map(|p| camera.project_normalized(*p))
        .collect();
    resample(&track, TRACE_POINTS)
        .into_iter()
        .map(narrow)
        .collect()
}

/// Make the labelled scene `id` at `camera`'s size, drawing from `rng`.
pub fn labelled_scene(
    id: u32,
    camera: &PosedCamera,
    mix: SceneMix,
    rng: &mut ChaCha8Rng,
) -> Result<LabelledScene, SimError> {
    let native = simpler_camera(640, 480)?;
    let task = Task::ALL[id as usize % Task::ALL.len()];
    let mut sim = WidowXWorld::new(SimConfig {
        width: camera.width(),
        height: camera.height(),
        grasp_hint: true,
    })?;
    let mut planner = MotionPlanner::new(PlannerConfig::default())
        .map_err(|e| SimError::InvalidArgument(e.to_string()))?;
    let instructed = draw_fraction(mix.instructed, rng);
    let reworded = draw_fraction(mix.reworded, rng);
    let (assignment, key) = task_assignment(task, instructed, rng);
    for _ in 0..MAX_ATTEMPTS {
        let layout = if instructed {
            assignment.instructed_layout(rng)
        } else {
            assignment.random_layout(rng, MAX_DISTRACTORS)
        };
        let lighting = jittered_lighting(rng);
        let episode = Episode::new(assignment.clone(), layout.clone())?;
        let frame = episode.render(camera, &lighting);
        let targets = oracle::ground_truth(&episode);
        let Some(labels) = Labels::of(&episode, &frame, camera, &targets) else {
            continue;
        };
        let distractors = visible_distractors(&episode, &frame);
        // The scripted episode that gives the trace.
        let observation = sim.start_with(assignment.clone(), layout)?;
        if !scripted_episode(&mut sim, &mut planner, &key, &observation, &targets)? {
            continue;
        }
        let trace = source_trace(&sim, camera);
        let scene: Vec<ObjectKind> = episode.world.objects.iter().map(|o| o.model.kind).collect();
        let wording = reworded
            .then(|| language::reworded(&scene, rng))
            .flatten()
            .unwrap_or_else(|| language::Wording {
                instruction: assignment.instruction.clone(),
                source: episode.world.objects[SOURCE].model.description.clone(),
                goal: episode.world.objects[GOAL].model.description.clone(),
            });
        let distractors = counterfactuals(distractors, assignment.goal, &wording);
        let files = SampleFiles::for_id(id);
        let (w, h) = (frame.width, frame.height);
        let rgb = if (native.width(), native.height()) == (w, h) {
            frame.rgb_image()
        } else {
            episode
                .render(&native, &lighting)
                .rgb_image()
                .resized_area(w, h)
                .map_err(|e| SimError::InvalidArgument(e.to_string()))?
        };
        let sample = SampleRecord {
            id,
            task: key.clone(),
            instruction: wording.instruction,
            source: wording.source,
            goal: wording.goal,
            rgb: files.rgb,
            depth: files.depth,
            source_mask: files.source_mask,
            part_mask: files.part_mask,
            goal_mask: files.goal_mask,
            pick_point: narrow(labels.pick_point),
            source_bbox: narrow(labels.source_bbox),
            part_bbox: narrow(labels.part_bbox),
            goal_bbox: narrow(labels.goal_bbox),
            place_point: narrow(labels.place_point),
            trace,
            distractors,
        };
        // A label the schema refuses (a waypoint that left the frame) is a
        // layout to redraw, not a data set to abort.
        if sample.validate(TRACE_POINTS).is_err() {
            continue;
        }
        return Ok(LabelledScene {
            rgb,
            sample,
            frame,
            source_mask: labels.source_mask,
            part_mask: labels.part_mask,
            goal_mask: labels.goal_mask,
        });
    }
    Err(SimError::InvalidArgument(format!(
        "sample {id} ({key}): no successful scripted episode in {MAX_ATTEMPTS} random layouts"
    )))
}

/// The labelled episode's demonstration: the built-in planner with the
/// simulator's ground-truth grasp and obstacle boxes (labels may use what
/// the simulator knows). Whether it succeeded.
fn scripted_episode(
    sim: &mut WidowXWorld,
    planner: &mut MotionPlanner,
    task: &str,
    observation: &pvla_interface::Observation,
    targets: &oracle::OracleTargets,
) -> Result<bool, SimError> {
    let sim_error = |e: pvla_execution::ExecutionError| SimError::InvalidArgument(e.to_string());
    let grasp = sim.grasp_hint(targets.pick.to_array()).ok();
    let Some(grasp) = grasp else {
        return Ok(false);
    };
    let target = |slot: &str, position: glam::DVec3, grasp| SlotTarget {
        grasp,
        ..SlotTarget::point(slot, "ground_truth", position.to_array(), [0.0, 0.0])
    };
    let collision = CollisionWorld {
        source: CollisionSource::Simulator,
        obstacles: sim.collision_boxes().map_err(sim_error)?,
    };
    let spec = EpisodeSpec {
        task: task.into(),
        episode: 0,
        seed: None,
    };
    let report = drive(
        sim,
        planner,
        &spec,
        vec![
            target("pick", targets.pick, Some(grasp)),
            target("place", targets.place, None),
        ],
        observation,
        collision,
        DriveLimits::default(),
    )
    .map_err(sim_error)?;
    Ok(report.outcome.success)
}

/// Write `n` samples of size `width` x `height` from `seed` and `mix` into `out`, made
/// by `threads` workers (at least one). `progress` is called with the number
/// of samples written so far; `samples.jsonl` is written in id order.
pub fn generate(
    out: &Path,
    n: u32,
    seed: u64,
    (width, height): (u32, u32),
    mix: SceneMix,
    threads: usize,
    mut progress: impl FnMut(u32),
) -> Result<Manifest, SimError> {
    mix.validate().map_err(SimError::InvalidArgument)?;
    let camera = simpler_camera(width, height)?;
    let mut manifest = Manifest::new(
        format!("pvla-widowx-sim {}", env!("CARGO_PKG_VERSION")),
        seed,
        n as usize,
        (width, height),
        Some(camera.to_model()),
    );
    manifest.scene_mix = (mix != SceneMix::default()).then_some(mix);
    manifest.create(out)?;
    let mut samples = RecordWriter::create(out)?;

    // Workers take ids from a shared counter and send finished samples back;
    // this thread writes the JSONL lines in id order as they become ready.
    let next = std::sync::atomic::AtomicU32::new(0);
    let (tx, rx) = std::sync::mpsc::channel::<(u32, Result<SampleRecord, SimError>)>();
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            let tx = tx.clone();
            let (next, camera) = (&next, &camera);
            scope.spawn(move || {
                loop {
                    let id = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if id >= n {
                        break;
                    }
                    let result = write_sample(out, id, seed, camera, mix);
                    let failed = result.is_err();
                    if tx.send((id, result)).is_err() || failed {
                        // Stop taking ids: the writer has what it needs to report.
                        next.store(n, std::sync::atomic::Ordering::Relaxed);
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut ready = std::collections::BTreeMap::new();
        let mut written = 0u32;
        for (id, result) in rx {
            ready.insert(id, result?);
            while let Some(sample) = ready.remove(&written) {
                samples.write(&sample)?;
                written += 1;
                progress(written);
            }
        }
        Ok::<(), SimError>(())
    })?;
    samples.finish()?;
    Ok(manifest)
}

/// Make sample `id` and write its images; returns its JSONL record.
fn write_sample(
    out: &Path,
    id: u32,
    seed: u64,
    camera: &PosedCamera,
    mix: SceneMix,
) -> Result<SampleRecord, SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(u64::from(id));
    let scene = labelled_scene(id, camera, mix, &mut rng)?;
    let s = scene.sample;
    let (w, h) = (camera.width(), camera.height());
    imaging::save_rgb_image(&scene.rgb, &out.join(&s.rgb))?;
    imaging::save_depth_mm(&scene.frame, &out.join(&s.depth))?;
    imaging::save_mask(&scene.source_mask, w, h, &out.join(&s.source_mask))?;
    imaging::save_mask(&scene.part_mask, w, h, &out.join(&s.part_mask))?;
    imaging::save_mask(&scene.goal_mask, w, h, &out.join(&s.goal_mask))?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resample_keeps_ends_and_spacing() {
        let line = [[0.0, 0.0], [0.5, 0.0], [0.5, 0.5]];
        let r = resample(&line, 8);
        assert_eq!(r.len(), 8);
        assert_eq!(r[0], [0.0, 0.0]);
        assert!((r[7][0] - 0.5).abs() < 1e-12 && (r[7][1] - 0.5).abs() < 1e-12);
        // On a straight line, equal arc steps are equal point distances.
        let straight = resample(&[[0.0, 0.0], [0.2, 0.0], [0.7, 0.0]], 8);
        for k in 1..8 {
            assert!(
                (straight[k][0] - straight[k - 1][0] - 0.1).abs() < 1e-9,
                "{straight:?}"
            );
        }
    }
}
