//! `[camera]`: intrinsics, the camera's pose in the robot frame, and how
//! depth is read at a target pixel, resolved into `pvla-geometry` types.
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
//! min_m = 0.05                         # valid depth range, metres (both or neither;
//! max_m = 3.0                          #   neither means any positive depth)
//! ```
//!
//! The geometry crate owns what a valid camera, pose and depth policy are;
//! this module reads the numbers and reports the geometry crate's verdict at
//! the value in the file. A preset together with explicit intrinsics or
//! extrinsics is an error: a camera is one or the other, never a silent mix.

use glam::DVec3;
use pvla_geometry::{
    CAMERA_PRESET_NAMES, CameraPreset, DepthLookup, DepthPolicy, DepthRange, GeometryError,
    PinholeCamera, RigidTransform,
};

use crate::document::Node;
use crate::error::{ContractsError, PipelineDiagnostic};
use crate::reader::{Result, TableReader, float_array};
use crate::source::Location;

/// The resolved `[camera]`.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSetup {
    /// The preset's name, when the camera is one.
    pub preset: Option<String>,
    pub camera: PinholeCamera,
    /// T_r<-c: OpenCV camera-frame points to the robot frame.
    pub robot_from_camera: RigidTransform,
    pub depth: DepthPolicy,
    /// The `[camera]` table.
    pub at: Location,
}

impl CameraSetup {
    /// The camera as it crosses an executor boundary.
    pub fn camera_model(&self) -> crate::execution::CameraModel {
        pvla_geometry::PosedCamera {
            intrinsics: self.camera,
            robot_from_camera: self.robot_from_camera,
        }
        .to_model()
    }
}

pub(super) const TABLE: &str = "[camera]";
pub(super) const KEYS: &[&str] = &[
    "preset",
    "width",
    "height",
    "fx",
    "fy",
    "cx",
    "cy",
    "robot_from_camera",
    "depth",
];
pub(super) const POSE_TABLE: &str = "[camera.robot_from_camera]";
pub(super) const POSE_KEYS: &[&str] = &["translation", "rotation_xyzw", "rotation_wxyz"];
pub(super) const DEPTH_TABLE: &str = "[camera.depth]";
pub(super) const DEPTH_KEYS: &[&str] = &["policy", "k", "min_m", "max_m"];

const INTRINSIC_KEYS: [&str; 6] = ["width", "height", "fx", "fy", "cx", "cy"];

/// The geometry crate's verdict on a value of `table`, at that value.
fn rejected(table: &str, at: &Location, error: GeometryError) -> ContractsError {
    PipelineDiagnostic::new(at.clone(), format!("{table}: {error}"))
        .with_label("rejected")
        .into()
}

pub(super) fn read(node: &Node) -> Result<CameraSetup> {
    let t = TableReader::new(node, TABLE, KEYS)?;
    let (preset, camera, robot_from_camera) = match t.opt_string("preset")? {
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
            let found = CameraPreset::by_name(&preset.value).map_err(|_| {
                PipelineDiagnostic::new(
                    preset.at.clone(),
                    format!("unknown camera preset `{}` in [camera]", preset.value),
                )
                .with_label("unknown preset")
                .with_help(format!("known presets: {CAMERA_PRESET_NAMES}"))
            })?;
            (Some(preset.value), found.camera, found.robot_from_camera)
        }
        None => (None, read_intrinsics(&t)?, read_pose(&t)?),
    };
    let depth = read_depth(&t)?;
    Ok(CameraSetup {
        preset,
        camera,
        robot_from_camera,
        depth,
        at: node.at.clone(),
    })
}

fn read_intrinsics(t: &TableReader<'_>) -> Result<PinholeCamera> {
    let width = t.u32("width")?;
    let height = t.u32("height")?;
    let fx = t.float("fx")?;
    let fy = t.float("fy")?;
    let cx = t.float("cx")?;
    let cy = t.float("cy")?;
    PinholeCamera::new(
        width.value,
        height.value,
        fx.value,
        fy.value,
        cx.value,
        cy.value,
    )
    .map_err(|error| {
        let at = match &error {
            GeometryError::InvalidCamera { name, .. } => match *name {
                "fx" => &fx.at,
                "fy" => &fy.at,
                "cx" => &cx.at,
                _ => &cy.at,
            },
            // The size error names both sides: point at the one too small.
            _ if width.value == 0 => &width.at,
            _ if height.value == 0 => &height.at,
            _ => t.at,
        };
        rejected(TABLE, at, error)
    })
    .and_then(|camera| {
        // A principal point may leave the image (a crop), but not by more
        // than the image's own size: beyond that it is a typo or a camera
        // of another resolution.
        for (name, value, side, at) in [
            ("cx", cx.value, width.value, &cx.at),
            ("cy", cy.value, height.value, &cy.at),
        ] {
            let side = f64::from(side);
            if value < -side || value > 2.0 * side {
                return Err(PipelineDiagnostic::new(
                    at.clone(),
                    format!(
                        "principal point {name} = {value} lies far outside the {}x{} image of [camera] (allowed: -{side} to {})",
                        width.value,
                        height.value,
                        2.0 * side
                    ),
                )
                .with_label("rejected")
                .with_help("cx and cy are pixels of this camera's image; near its centre for most cameras")
                .into());
            }
        }
        Ok(camera)
    })
}

fn read_pose(t: &TableReader<'_>) -> Result<RigidTransform> {
    let node = t.required("robot_from_camera")?;
    let p = TableReader::new(node, POSE_TABLE, POSE_KEYS)?;
    let translation = DVec3::from_array(float_array::<3>(
        p.required("translation")?,
        &p.field("translation"),
    )?);
    let (q, transform) = match (p.get("rotation_xyzw"), p.get("rotation_wxyz")) {
        (Some(q), None) => {
            let xyzw = float_array::<4>(q, &p.field("rotation_xyzw"))?;
            check_unit(q, &p.field("rotation_xyzw"), xyzw)?;
            (q, RigidTransform::from_quat_xyzw(translation, xyzw))
        }
        (None, Some(q)) => {
            let wxyz = float_array::<4>(q, &p.field("rotation_wxyz"))?;
            check_unit(q, &p.field("rotation_wxyz"), wxyz)?;
            (q, RigidTransform::from_quat_wxyz(translation, wxyz))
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
    transform.map_err(|error| rejected(POSE_TABLE, &q.at, error))
}

/// A quaternion typed into a file must be unit to within 1e-3 (a few
/// decimals); further off, it is more likely a wrong digit than a rotation
/// the author meant, so it is refused rather than normalized.
fn check_unit(node: &Node, field: &str, q: [f64; 4]) -> Result<()> {
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(ContractsError::at(
            &node.at,
            format!("{field}: rotation must be a unit quaternion, its norm is {norm}"),
        ));
    }
    Ok(())
}

fn read_depth(t: &TableReader<'_>) -> Result<DepthPolicy> {
    let node = t.required("depth")?;
    let d = TableReader::new(node, DEPTH_TABLE, DEPTH_KEYS)?;
    let policy = d.string("policy")?;
    let window = |make: fn(u32) -> pvla_geometry::Result<DepthLookup>| -> Result<DepthLookup> {
        let k = d.u32("k")?;
        make(k.value).map_err(|error| rejected(DEPTH_TABLE, &k.at, error))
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
        "window" => window(DepthLookup::window_median)?,
        "exact_or_window" => window(DepthLookup::exact_or_window_median)?,
        other => {
            return Err(PipelineDiagnostic::new(
                policy.at.clone(),
                format!("unknown depth policy `{other}` in [camera.depth]"),
            )
            .with_help("policies: exact, window, exact_or_window")
            .into());
        }
    };
    let range = match (d.opt_float("min_m")?, d.opt_float("max_m")?) {
        (None, None) => {
            DepthRange::new(0.0, f64::INFINITY).map_err(|e| rejected(DEPTH_TABLE, &node.at, e))?
        }
        (Some(min), Some(max)) => DepthRange::new(min.value, max.value).map_err(|error| {
            // The range error is about min unless min alone is fine.
            let at = if min.value.is_finite() && min.value >= 0.0 {
                &max.at
            } else {
                &min.at
            };
            rejected(DEPTH_TABLE, at, error)
        })?,
        (Some(_), None) => return Err(d.missing("max_m")),
        (None, Some(_)) => return Err(d.missing("min_m")),
    };
    Ok(DepthPolicy::new(lookup, range))
}
