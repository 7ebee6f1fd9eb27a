//! `[camera]`: intrinsics, the camera's pose in the robot frame, and how
//! depth is read at a target pixel.
//!
//! ```toml
//! [camera]
//! preset = "simpler_env_3rd_view"      # or the explicit form below
//!
//! # width = 640, height = 480, fx = 623.588, fy = 623.588, cx = 319.501, cy = 239.545
//! # [camera.robot_from_camera]         # T_r<-c, OpenCV camera axes
//! # translation = [0.0, -0.16, 0.36]   # metres
//! # rotation_xyzw = [...]              # or rotation_wxyz = [...]
//!
//! [camera.depth]
//! policy = "exact_or_window"           # "exact" | "window" | "exact_or_window"
//! k = 5                                # odd window size, window policies only
//! min_m = 0.05                         # valid depth range, metres (both or neither)
//! max_m = 3.0
//! ```
//!
//! A preset and explicit intrinsics or extrinsics together are an error: a
//! camera is one or the other, never a silent mix.

use crate::document::Node;
use crate::error::{ContractsError, PipelineDiagnostic};
use crate::reader::{Result, TableReader, float_array};
use crate::source::Location;

/// Names of the camera presets.
pub const CAMERA_PRESETS: [&str; 1] = ["simpler_env_3rd_view"];

/// Pinhole intrinsics, pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// T_r<-c: maps OpenCV camera-frame points into the robot frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotFromCamera {
    /// Camera origin in the robot frame, metres.
    pub translation: [f64; 3],
    /// Unit quaternion, xyzw.
    pub rotation_xyzw: [f64; 4],
}

/// How depth is read at a target pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthLookup {
    /// The pixel's own reading; an invalid one is an error.
    Exact,
    /// The median of the valid readings in a `size` x `size` window.
    WindowMedian { size: u32 },
    /// The pixel's own reading when valid, else the window median.
    ExactOrWindowMedian { size: u32 },
}

/// The depth lookup and the depths trusted, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthPolicy {
    pub lookup: DepthLookup,
    pub min_m: f64,
    /// `f64::INFINITY` when no range is given.
    pub max_m: f64,
}

/// The resolved `[camera]`.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSetup {
    /// The preset's name, when the camera is one.
    pub preset: Option<String>,
    pub intrinsics: Intrinsics,
    pub robot_from_camera: RobotFromCamera,
    pub depth: DepthPolicy,
    /// The `[camera]` table.
    pub at: Location,
}

impl CameraSetup {
    /// The camera as it crosses an executor boundary.
    pub fn camera_model(&self) -> crate::execution::CameraModel {
        let k = self.intrinsics;
        crate::execution::CameraModel {
            width: k.width,
            height: k.height,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            robot_from_camera_translation: self.robot_from_camera.translation,
            robot_from_camera_rotation_xyzw: self.robot_from_camera.rotation_xyzw,
        }
    }
}

const INTRINSIC_KEYS: [&str; 6] = ["width", "height", "fx", "fy", "cx", "cy"];

pub(crate) fn read(node: &Node) -> Result<CameraSetup> {
    let t = TableReader::new(
        node,
        "[camera]",
        &[
            "preset",
            "width",
            "height",
            "fx",
            "fy",
            "cx",
            "cy",
            "robot_from_camera",
            "depth",
        ],
    )?;
    let (preset, intrinsics, robot_from_camera) = match t.opt_string("preset")? {
        Some(preset) => {
            if let Some(key) = INTRINSIC_KEYS
                .iter()
                .chain(&["robot_from_camera"])
                .find(|k| t.has(k))
            {
                return Err(PipelineDiagnostic::new(
                    t.key_at(key).unwrap_or(&node.at).clone(),
                    format!("[camera] sets both `preset` and `{key}`"),
                )
                .with_help("a camera is a preset or explicit intrinsics and extrinsics, not both")
                .into());
            }
            let Some((k, pose)) = preset_values(&preset.value) else {
                return Err(PipelineDiagnostic::new(
                    preset.at.clone(),
                    format!("unknown camera preset `{}`", preset.value),
                )
                .with_help(format!("known presets: {}", CAMERA_PRESETS.join(", ")))
                .into());
            };
            (Some(preset.value), k, pose)
        }
        None => (None, read_intrinsics(&t)?, read_pose(&t)?),
    };
    let depth = read_depth(&t)?;
    Ok(CameraSetup {
        preset,
        intrinsics,
        robot_from_camera,
        depth,
        at: node.at.clone(),
    })
}

fn read_intrinsics(t: &TableReader<'_>) -> Result<Intrinsics> {
    let size = |key: &str| -> Result<u32> {
        let v = t.u32(key)?;
        if v.value == 0 {
            return Err(ContractsError::at(
                &v.at,
                format!("{} must be at least 1 pixel, got 0", t.field(key)),
            ));
        }
        Ok(v.value)
    };
    let width = size("width")?;
    let height = size("height")?;
    let focal = |key: &str| -> Result<f64> {
        let v = t.float(key)?;
        if v.value <= 0.0 {
            return Err(ContractsError::at(
                &v.at,
                format!("{} must be positive, got {}", t.field(key), v.value),
            ));
        }
        Ok(v.value)
    };
    let fx = focal("fx")?;
    let fy = focal("fy")?;
    let cx = t.float("cx")?.value;
    let cy = t.float("cy")?.value;
    Ok(Intrinsics {
        width,
        height,
        fx,
        fy,
        cx,
        cy,
    })
}

fn read_pose(t: &TableReader<'_>) -> Result<RobotFromCamera> {
    let node = t.required("robot_from_camera")?;
    let p = TableReader::new(
        node,
        "[camera.robot_from_camera]",
        &["translation", "rotation_xyzw", "rotation_wxyz"],
    )?;
    let translation = float_array::<3>(p.required("translation")?, &p.field("translation"))?;
    let rotation_xyzw = match (p.get("rotation_xyzw"), p.get("rotation_wxyz")) {
        (Some(q), None) => unit(q, float_array::<4>(q, &p.field("rotation_xyzw"))?)?,
        (None, Some(q)) => {
            let [w, x, y, z] = float_array::<4>(q, &p.field("rotation_wxyz"))?;
            unit(q, [x, y, z, w])?
        }
        (Some(_), Some(q)) => {
            return Err(ContractsError::at(
                &q.at,
                "[camera.robot_from_camera] gives both `rotation_xyzw` and `rotation_wxyz`: give one",
            ));
        }
        (None, None) => {
            return Err(PipelineDiagnostic::new(
                node.at.clone(),
                "missing key `rotation_xyzw` (or `rotation_wxyz`) in [camera.robot_from_camera]",
            )
            .into());
        }
    };
    Ok(RobotFromCamera {
        translation,
        rotation_xyzw,
    })
}

/// Accept a quaternion within 1e-3 of unit norm (values typed with a few
/// decimals) and normalize it; anything further off is a mistake.
fn unit(node: &Node, q: [f64; 4]) -> Result<[f64; 4]> {
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(ContractsError::at(
            &node.at,
            format!("rotation must be a unit quaternion, its norm is {norm}"),
        ));
    }
    Ok(q.map(|c| c / norm))
}

fn read_depth(t: &TableReader<'_>) -> Result<DepthPolicy> {
    let node = t.required("depth")?;
    let d = TableReader::new(node, "[camera.depth]", &["policy", "k", "min_m", "max_m"])?;
    let policy = d.string("policy")?;
    let window = || -> Result<u32> {
        let k = d.u32("k")?;
        if k.value % 2 == 0 {
            return Err(ContractsError::at(
                &k.at,
                format!(
                    "`k` in [camera.depth] must be odd (the window is centred on the pixel), got {}",
                    k.value
                ),
            ));
        }
        Ok(k.value)
    };
    let lookup = match policy.value.as_str() {
        "exact" => {
            if let Some(at) = d.key_at("k") {
                return Err(ContractsError::at(
                    at,
                    "`k` in [camera.depth] applies only to the window policies",
                ));
            }
            DepthLookup::Exact
        }
        "window" => DepthLookup::WindowMedian { size: window()? },
        "exact_or_window" => DepthLookup::ExactOrWindowMedian { size: window()? },
        other => {
            return Err(PipelineDiagnostic::new(
                policy.at.clone(),
                format!("unknown depth policy `{other}`"),
            )
            .with_help("policies: exact, window, exact_or_window")
            .into());
        }
    };
    let (min_m, max_m) = match (d.opt_float("min_m")?, d.opt_float("max_m")?) {
        (None, None) => (0.0, f64::INFINITY),
        (Some(min), Some(max)) => {
            if min.value < 0.0 {
                return Err(ContractsError::at(
                    &min.at,
                    format!(
                        "`min_m` in [camera.depth] must be non-negative, got {}",
                        min.value
                    ),
                ));
            }
            if max.value <= min.value {
                return Err(ContractsError::at(
                    &max.at,
                    format!(
                        "`max_m` in [camera.depth] must be greater than `min_m` ({}), got {}",
                        min.value, max.value
                    ),
                ));
            }
            (min.value, max.value)
        }
        (Some(_), None) => return Err(d.missing("max_m")),
        (None, Some(_)) => return Err(d.missing("min_m")),
    };
    Ok(DepthPolicy {
        lookup,
        min_m,
        max_m,
    })
}

/// SimplerEnv's `3rd_view_camera` (REFERENCE.md): K, and its ManiSkill
/// mounting pose relative to `base_link` composed with the fixed rotation
/// from ManiSkill's camera link (x forward, y left, z up) to the OpenCV
/// optical frame (x right, y down, z forward).
fn preset_values(name: &str) -> Option<(Intrinsics, RobotFromCamera)> {
    match name {
        "simpler_env_3rd_view" => {
            let k = Intrinsics {
                width: 640,
                height: 480,
                fx: 623.588,
                fy: 623.588,
                cx: 319.501,
                cy: 239.545,
            };
            let link_wxyz = [0.8992917, -0.09263245, 0.35892478, 0.23209205];
            // R_link<-optical has columns (0,-1,0), (0,0,-1), (1,0,0):
            // the quaternion wxyz (1/2)(1, -1, 1, -1).
            let optical_wxyz = [0.5, -0.5, 0.5, -0.5];
            let [w, x, y, z] = quat_mul_wxyz(link_wxyz, optical_wxyz);
            let norm = (w * w + x * x + y * y + z * z).sqrt();
            Some((
                k,
                RobotFromCamera {
                    translation: [0.0, -0.16, 0.36],
                    rotation_xyzw: [x / norm, y / norm, z / norm, w / norm],
                },
            ))
        }
        _ => None,
    }
}

fn quat_mul_wxyz(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [w1, x1, y1, z1] = a;
    let [w2, x2, y2, z2] = b;
    [
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ]
}
