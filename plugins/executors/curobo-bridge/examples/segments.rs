//! The 4 Bridge tasks' segments planned by two planners side by side: the
//! built-in `pvla-motion` (in process) and a sidecar already serving the
//! planner protocol (curobo-metal or real cuRobo; `check.sh` starts one).
//!
//! ```sh
//! cargo run --release -p pvla-curobo-bridge --example segments -- \
//!     --endpoint tcp/127.0.0.1:7460 --episodes 6 --out docs/results/curobo/segments.txt
//! ```
//!
//! The segments are those the planner executor plans in the main job
//! (approach, descend, lift, transfer, lower, retreat), recorded from oracle
//! episodes of the `motion-planner` executor on the WidowX world, run by
//! the runner with the main job's pipeline (ground-truth slot points,
//! grasps from perception, obstacles from depth): every
//! `set_world` + `plan_pose` pair it sent, start joints included. Each
//! recorded segment is then asked of both planners, so both plan exactly
//! the same requests. Each plan is also checked in pvla-motion's model: the
//! last row within 5 mm of the goal, and every row clear of the segment's
//! obstacles.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use glam::DVec3;
use pvla_interface::EpisodeSpec;
use pvla_motion::{OrientedBox, RobotModel};
use pvla_motion_planner::planner::{
    InProcessPlanner, PlanJointRequest, PlanPoseRequest, PlanResult, Planner, PlannerDescription,
    SetWorldRequest,
};
use pvla_motion_planner::remote::RemotePlanner;
use pvla_motion_planner::{MotionPlanner, PlannerError};
use pvla_transport::ZenohConfig;

#[path = "../tests/oracle/mod.rs"]
mod oracle;

const TASKS: [&str; 4] = [
    "spoon_on_towel",
    "carrot_on_plate",
    "stack_cube",
    "eggplant_in_basket",
];
/// The pick-and-place's planned segments, in the order the executor plans them.
const SEGMENTS: [&str; 6] = [
    "approach", "descend", "lift", "transfer", "lower", "retreat",
];
/// How close to the goal a plan's last row must bring the tool.
const GOAL_TOLERANCE_M: f64 = 0.005;

/// One recorded segment: the world and the request, as the executor sent them.
#[derive(Clone)]
struct Recorded {
    task: &'static str,
    segment: &'static str,
    world: SetWorldRequest,
    request: PlanPoseRequest,
}

/// pvla-motion in process, recording every segment the executor asks of it.
struct Recorder {
    inner: InProcessPlanner,
    world: Option<SetWorldRequest>,
    requests: Arc<Mutex<Vec<(SetWorldRequest, PlanPoseRequest)>>>,
}

impl Planner for Recorder {
    fn describe(&mut self) -> Result<PlannerDescription, PlannerError> {
        self.inner.describe()
    }
    fn set_world(&mut self, request: &SetWorldRequest) -> Result<(), PlannerError> {
        self.world = Some(request.clone());
        self.inner.set_world(request)
    }
    fn plan_pose(&mut self, request: &PlanPoseRequest) -> Result<PlanResult, PlannerError> {
        if let Some(world) = &self.world {
            self.requests
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner())
                .push((world.clone(), request.clone()));
        }
        self.inner.plan_pose(request)
    }
    fn plan_joint(&mut self, request: &PlanJointRequest) -> Result<PlanResult, PlannerError> {
        self.inner.plan_joint(request)
    }
}

struct Args {
    endpoint: String,
    key: String,
    episodes: u32,
    out: Option<String>,
    timeout: Duration,
}

fn args() -> Result<Args, String> {
    let mut a = Args {
        endpoint: "tcp/127.0.0.1:7460".into(),
        key: "pvla/planner/curobo".into(),
        episodes: 6,
        out: None,
        timeout: Duration::from_secs(300),
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or(format!("{flag} needs a value"));
        match flag.as_str() {
            "--endpoint" => a.endpoint = value()?,
            "--key" => a.key = value()?,
            "--episodes" => {
                let v = value()?;
                a.episodes = v
                    .parse()
                    .ok()
                    .filter(|n| (1..=24).contains(n))
                    .ok_or(format!("--episodes must be 1..=24, got `{v}`"))?;
            }
            "--out" => a.out = Some(value()?),
            "--timeout-s" => {
                let v = value()?;
                a.timeout = v
                    .parse()
                    .ok()
                    .filter(|s: &f64| s.is_finite() && *s > 0.0)
                    .map(Duration::from_secs_f64)
                    .ok_or(format!("--timeout-s must be a positive number, got `{v}`"))?;
            }
            other => {
                return Err(format!(
                    "unknown argument `{other}` (--endpoint, --key, --episodes, --out, --timeout-s)"
                ));
            }
        }
    }
    Ok(a)
}

/// The segments the motion-planner executor plans on `episodes` oracle
/// episodes of each task.
fn record(episodes: u32) -> Result<Vec<Recorded>, String> {
    let model = RobotModel::wx250s();
    let specs: Vec<EpisodeSpec> = TASKS
        .iter()
        .flat_map(|task| {
            (0..episodes).map(|episode| EpisodeSpec {
                task: (*task).into(),
                episode,
                seed: None,
            })
        })
        .collect();
    let (pipeline, targets) = (oracle::main_pipeline(), oracle::targets(&specs));
    let mut out = Vec::new();
    for task in TASKS {
        for episode in 0..episodes {
            let requests = Arc::new(Mutex::new(Vec::new()));
            let recorder = Recorder {
                inner: InProcessPlanner::new(model.clone()),
                world: None,
                requests: Arc::clone(&requests),
            };
            let executor = MotionPlanner::with_planner(
                "motion-planner",
                Default::default(),
                model.clone(),
                Box::new(recorder),
            )
            .map_err(|e| e.to_string())?;
            let spec = EpisodeSpec {
                task: task.into(),
                episode,
                seed: None,
            };
            oracle::runner(&pipeline, &targets, Box::new(executor))
                .run(&oracle::planned(&spec))
                .map_err(|e| format!("{task} episode {episode}: {e}"))?;
            let recorded = requests
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner());
            for (i, (w, r)) in recorded.iter().enumerate() {
                out.push(Recorded {
                    task,
                    segment: SEGMENTS.get(i).copied().unwrap_or("extra"),
                    world: w.clone(),
                    request: r.clone(),
                });
            }
        }
    }
    Ok(out)
}

/// One planner's answer to one segment.
struct Answer {
    status: String,
    solve_s: f64,
    /// Client-side wall clock of the call (transport included).
    wall_s: f64,
    /// Success, and the plan checked in pvla-motion's model.
    verified: bool,
}

fn ask(planner: &mut dyn Planner, seg: &Recorded, model: &RobotModel) -> Result<Answer, String> {
    let started = Instant::now();
    planner
        .set_world(&seg.world)
        .map_err(|e| format!("set_world: {e}"))?;
    let plan = planner
        .plan_pose(&seg.request)
        .map_err(|e| format!("{} {}: {e}", seg.task, seg.segment))?;
    let wall_s = started.elapsed().as_secs_f64();
    let verified = match &plan.trajectory {
        Some(t) if plan.success() => verify(t, seg, model)?,
        _ => false,
    };
    Ok(Answer {
        status: plan.status,
        solve_s: plan.solve_time_s,
        wall_s,
        verified,
    })
}

/// The last row reaches the goal position and no row penetrates an obstacle,
/// in pvla-motion's model.
fn verify(
    t: &pvla_interface::JointTrajectory,
    seg: &Recorded,
    model: &RobotModel,
) -> Result<bool, String> {
    let boxes = seg
        .world
        .cuboids
        .iter()
        .map(OrientedBox::try_from)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| e.to_string())?;
    let Some(last) = t.positions.last() else {
        return Ok(false);
    };
    let end = model.end_effector_pose(last).map_err(|e| e.to_string())?;
    if (end.position - DVec3::from_array(seg.request.goal.position)).length() > GOAL_TOLERANCE_M {
        return Ok(false);
    }
    for q in &t.positions {
        if model
            .min_obstacle_distance(q, &boxes)
            .map_err(|e| e.to_string())?
            < 0.0
        {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Percentile `p` in [0, 1] of sorted `v` (nearest rank).
fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() as f64 - 1.0) * p).round() as usize]
}

fn times(v: &mut [f64]) -> String {
    v.sort_by(f64::total_cmp);
    format!(
        "p50 {:>8.1} ms  p90 {:>8.1} ms  max {:>8.1} ms",
        percentile(v, 0.5) * 1e3,
        percentile(v, 0.9) * 1e3,
        v.last().copied().unwrap_or(f64::NAN) * 1e3
    )
}

fn report(name: &str, segs: &[Recorded], answers: &[Answer]) -> String {
    let mut out = String::new();
    let ok = answers.iter().filter(|a| a.status == "Success").count();
    let verified = answers.iter().filter(|a| a.verified).count();
    let _ = writeln!(out, "{name}");
    let _ = writeln!(
        out,
        "  success {ok}/{n} (planner's status), verified {verified}/{n} (ends within {:.0} mm of the goal, no row in collision, in pvla-motion's model)",
        GOAL_TOLERANCE_M * 1e3,
        n = answers.len()
    );
    let mut statuses = BTreeMap::<&str, usize>::new();
    for a in answers {
        *statuses.entry(a.status.as_str()).or_default() += 1;
    }
    let _ = writeln!(out, "  statuses {statuses:?}");
    let mut solve: Vec<f64> = answers.iter().map(|a| a.solve_s).collect();
    let mut wall: Vec<f64> = answers.iter().map(|a| a.wall_s).collect();
    let _ = writeln!(out, "  solve time (planner's)  {}", times(&mut solve));
    let _ = writeln!(out, "  wall time per segment   {}", times(&mut wall));
    let _ = writeln!(out, "  per segment:");
    for segment in SEGMENTS {
        let mine: Vec<&Answer> = segs
            .iter()
            .zip(answers)
            .filter(|(s, _)| s.segment == segment)
            .map(|(_, a)| a)
            .collect();
        if mine.is_empty() {
            continue;
        }
        let ok = mine.iter().filter(|a| a.status == "Success").count();
        let mut solve: Vec<f64> = mine.iter().map(|a| a.solve_s).collect();
        let _ = writeln!(
            out,
            "    {segment:<9} success {ok:>3}/{:<3} solve {}",
            mine.len(),
            times(&mut solve)
        );
    }
    out
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("segments: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), String> {
    let args = args()?;
    let model = RobotModel::wx250s();
    let settings = ZenohConfig {
        connect: vec![args.endpoint.clone()],
        ..ZenohConfig::default()
    };
    let mut remote = RemotePlanner::connect(&settings, &args.key, args.timeout, args.timeout)
        .map_err(|e| e.to_string())?;
    let sidecar = remote.describe().map_err(|e| e.to_string())?;
    let mut local = InProcessPlanner::new(model.clone());
    let builtin = local.describe().map_err(|e| e.to_string())?;

    let started = Instant::now();
    let segs = record(args.episodes)?;
    eprintln!(
        "recorded {} segments of {} episodes in {:.1} s",
        segs.len(),
        TASKS.len() as u32 * args.episodes,
        started.elapsed().as_secs_f64()
    );
    let mut mine = Vec::new();
    let mut theirs = Vec::new();
    for (i, seg) in segs.iter().enumerate() {
        mine.push(ask(&mut local, seg, &model)?);
        let a = ask(&mut remote, seg, &model)?;
        eprintln!(
            "[{}/{}] {} {}: {} {:.3} s | {} {:.3} s",
            i + 1,
            segs.len(),
            seg.task,
            seg.segment,
            mine[i].status,
            mine[i].solve_s,
            a.status,
            a.solve_s
        );
        theirs.push(a);
    }
    let mut text = String::new();
    let _ = writeln!(
        text,
        "The 4 Bridge tasks' planned segments ({} episodes each, canonical layouts): {} segments \
         recorded from oracle episodes of the motion-planner executor on widowx-sim (grasps from \
         perception, obstacles from depth), each asked of both planners with the same start, goal \
         and cuboids.\n\
         Command: cargo run --release -p pvla-curobo-bridge --example segments -- --episodes {}\n",
        args.episodes,
        segs.len(),
        args.episodes
    );
    text.push_str(&report(
        &format!("{} (in process)", builtin.planner),
        &segs,
        &mine,
    ));
    text.push('\n');
    text.push_str(&report(
        &format!("{} (sidecar, {})", sidecar.planner, args.endpoint),
        &segs,
        &theirs,
    ));
    print!("{text}");
    if let Some(path) = &args.out {
        if let Some(dir) = std::path::Path::new(path).parent() {
            std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        }
        std::fs::write(path, &text).map_err(|e| format!("{path}: {e}"))?;
        eprintln!("wrote {path}");
    }
    Ok(())
}
