//! The exported robot files loaded in cuRobo (curobo-metal, or real cuRobo)
//! against pvla-motion's forward kinematics, on 200 random joint states
//! within the limits.
//!
//! ```sh
//! cargo run --release -p pvla-curobo-bridge --example fk -- \
//!     --python ~/.cache/pvla-curobo-venv/bin/python --out docs/results/curobo/fk.txt
//! ```
//!
//! Exports the robot (`pvla_motion::export`, what `pvla robot export`
//! writes) into a temporary directory, runs `curobo_fk.py` there (the
//! planner built as the sidecar builds it) and compares the tool frame:
//! position (m) and orientation (rad). Exits non-zero when a position is off
//! by 1e-4 m or more.

use std::fmt::Write as _;
use std::io::Write as _;
use std::process::{Command, Stdio};

use glam::{DQuat, DVec3};
use pvla_motion::{RobotDescription, RobotModel};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;

const STATES: usize = 200;
const SEED: u64 = 15;
const TOLERANCE_M: f64 = 1e-4;

#[derive(Deserialize)]
struct ToolPose {
    position: [f64; 3],
    quaternion_wxyz: [f64; 4],
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(true) => std::process::ExitCode::SUCCESS,
        Ok(false) => std::process::ExitCode::FAILURE,
        Err(e) => {
            eprintln!("fk: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<bool, String> {
    let mut python = "python3".to_string();
    let mut out = None;
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        match flag.as_str() {
            "--python" => python = it.next().ok_or("--python needs a value")?,
            "--out" => out = Some(it.next().ok_or("--out needs a value")?),
            other => return Err(format!("unknown argument `{other}` (--python, --out)")),
        }
    }
    let description = RobotDescription::wx250s();
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let urdf = pvla_motion::export::urdf(&description).map_err(|e| e.to_string())?;
    let config = pvla_motion::export::curobo_config(&description, "wx250s.urdf")
        .map_err(|e| e.to_string())?;
    std::fs::write(dir.path().join("wx250s.urdf"), urdf).map_err(|e| e.to_string())?;
    let config_path = dir.path().join("wx250s.yml");
    std::fs::write(&config_path, config).map_err(|e| e.to_string())?;

    let model = RobotModel::wx250s();
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let qs: Vec<Vec<f64>> = (0..STATES)
        .map(|_| model.random_configuration(&mut rng))
        .collect();
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("curobo_fk.py");
    let mut child = Command::new(&python)
        .arg(&script)
        .arg(&config_path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start `{python} {}`: {e}", script.display()))?;
    child
        .stdin
        .take()
        .ok_or("no stdin pipe")?
        .write_all(
            serde_json::to_string(&qs)
                .map_err(|e| e.to_string())?
                .as_bytes(),
        )
        .map_err(|e| e.to_string())?;
    let output = child.wait_with_output().map_err(|e| e.to_string())?;
    if !output.status.success() {
        return Err(format!(
            "`{python} {}` failed: {}",
            script.display(),
            output.status
        ));
    }
    let theirs: Vec<ToolPose> = serde_json::from_slice(&output.stdout)
        .map_err(|e| format!("curobo_fk.py's output is not a list of tool poses: {e}"))?;
    if theirs.len() != qs.len() {
        return Err(format!("asked {} poses, got {}", qs.len(), theirs.len()));
    }
    let (mut worst_p, mut worst_r, mut sum_p) = (0.0f64, 0.0f64, 0.0f64);
    for (q, p) in qs.iter().zip(&theirs) {
        let ours = model.end_effector_pose(q).map_err(|e| e.to_string())?;
        let [w, x, y, z] = p.quaternion_wxyz;
        let rotation = DQuat::from_xyzw(x, y, z, w).normalize();
        let e = (ours.position - DVec3::from_array(p.position)).length();
        worst_p = worst_p.max(e);
        sum_p += e;
        worst_r = worst_r.max(ours.orientation.angle_between(rotation));
    }
    let version = Command::new(&python)
        .args([
            "-c",
            "import importlib.metadata as m\nfor d in ('curobo-metal', 'nvidia-curobo', 'curobo'):\n    try:\n        print(d, m.version(d)); break\n    except m.PackageNotFoundError:\n        pass",
        ])
        .output()
        .ok()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_default();
    let passed = worst_p < TOLERANCE_M;
    let mut text = String::new();
    let _ = writeln!(
        text,
        "Tool frame (ee_gripper_link) FK of the exported wx250s files in {version} vs pvla-motion,\n\
         {STATES} joint states uniform within the joint limits (ChaCha8 seed {SEED}).\n\
         Command: cargo run --release -p pvla-curobo-bridge --example fk -- --python <venv>/bin/python\n\
         position error: max {worst_p:.3e} m, mean {:.3e} m (tolerance {TOLERANCE_M:.0e} m: {})\n\
         orientation error: max {worst_r:.3e} rad",
        sum_p / STATES as f64,
        if passed { "pass" } else { "FAIL" }
    );
    print!("{text}");
    if let Some(path) = out {
        if let Some(parent) = std::path::Path::new(&path).parent() {
            std::fs::create_dir_all(parent).map_err(|e| e.to_string())?;
        }
        std::fs::write(&path, &text).map_err(|e| format!("{path}: {e}"))?;
    }
    Ok(passed)
}
