//! The one error type of this crate: every variant carries the offending
//! value and says where it came from.

use thiserror::Error;

/// Why a depth reading cannot be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InvalidDepthReason {
    /// The sensor reported no reading (0).
    Zero,
    /// NaN or an infinity.
    NotFinite(f64),
    /// Finite and positive, but below the configured minimum.
    BelowMin { depth_m: f64, min_m: f64 },
    /// Finite and positive, but above the configured maximum.
    AboveMax { depth_m: f64, max_m: f64 },
    /// Negative depth.
    Negative(f64),
}

impl std::fmt::Display for InvalidDepthReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Zero => write!(f, "depth is 0 (no reading)"),
            Self::NotFinite(d) => write!(f, "depth is not finite ({d})"),
            Self::BelowMin { depth_m, min_m } => {
                write!(f, "depth {depth_m} m is below the minimum {min_m} m")
            }
            Self::AboveMax { depth_m, max_m } => {
                write!(f, "depth {depth_m} m is above the maximum {max_m} m")
            }
            Self::Negative(d) => write!(f, "depth {d} m is negative"),
        }
    }
}

/// Everything that can go wrong in `pvla-geometry`.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GeometryError {
    #[error("the observation has no depth image")]
    NoDepthImage,
    #[error("normalized coordinate {axis} = {value} is outside [0, 1]")]
    NormalizedOutOfRange { axis: char, value: f64 },

    #[error("pixel coordinate {axis} = {value} is not finite")]
    PixelNotFinite { axis: char, value: f64 },

    #[error("{what} has size {width}x{height}: both sides must be at least {min}")]
    ImageTooSmall {
        what: &'static str,
        width: u32,
        height: u32,
        min: u32,
    },

    #[error("heatmap of {width}x{height} needs {expected} logits, got {actual}")]
    HeatmapShape {
        width: u32,
        height: u32,
        expected: usize,
        actual: usize,
    },

    #[error("heatmap logit at row {row}, col {col} is NaN")]
    HeatmapNan { row: u32, col: u32 },

    #[error("camera parameter {name} = {value} is invalid: {reason}")]
    InvalidCamera {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },

    #[error("field of view {fov_rad} rad is invalid: it must be finite and in (0, pi)")]
    InvalidFieldOfView { fov_rad: f64 },

    #[error("point {point:?} cannot be projected: its depth z = {z} is not positive and finite")]
    NotInFrontOfCamera { point: [f64; 3], z: f64 },

    #[error("unknown camera preset {name:?}; known presets: {known}")]
    UnknownCameraPreset { name: String, known: &'static str },

    #[error("depth image of {width}x{height} needs {expected} values, got {actual}")]
    DepthShape {
        width: u32,
        height: u32,
        expected: usize,
        actual: usize,
    },

    #[error("depth scale {metres_per_unit} m per unit is invalid: it must be positive and finite")]
    InvalidDepthScale { metres_per_unit: f64 },

    #[error("depth range [{min_m}, {max_m}] m is invalid: {reason}")]
    InvalidDepthRange {
        min_m: f64,
        max_m: f64,
        reason: &'static str,
    },

    #[error("depth window size {size} is invalid: it must be odd and at least 1")]
    InvalidWindowSize { size: u32 },

    #[error("invalid depth at pixel (col {col}, row {row}): {reason}")]
    InvalidDepth {
        col: u32,
        row: u32,
        reason: InvalidDepthReason,
    },

    #[error(
        "no valid depth at pixel (col {col}, row {row}) ({reason}) nor anywhere in its {size}x{size} window"
    )]
    NoValidDepthInWindow {
        col: u32,
        row: u32,
        size: u32,
        reason: InvalidDepthReason,
    },

    #[error("pixel (col {col}, row {row}) is outside the {width}x{height} depth image")]
    PixelOutsideImage {
        col: i64,
        row: i64,
        width: u32,
        height: u32,
    },

    #[error(
        "depth image is {depth_width}x{depth_height} but the camera is {camera_width}x{camera_height}"
    )]
    DepthCameraSizeMismatch {
        depth_width: u32,
        depth_height: u32,
        camera_width: u32,
        camera_height: u32,
    },

    #[error("workspace crop {axis} range [{min}, {max}] is invalid: {reason}")]
    InvalidWorkspaceCrop {
        axis: char,
        min: f64,
        max: f64,
        reason: &'static str,
    },

    #[error("obstacle option {name} = {value} is invalid: {reason}")]
    InvalidObstacleOption {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },

    #[error(
        "no valid depth inside the workspace crop: read {read} pixels (stride {stride}), {valid} had a valid depth, none of them inside the crop"
    )]
    NoDepthInCrop {
        read: usize,
        valid: usize,
        stride: u32,
    },

    #[error(
        "no support plane among {points} cropped points: the densest horizontal slab (z = {z} m +- {band_m} m) holds {best} points, fewer than the {needed} needed"
    )]
    NoSupportPlane {
        points: usize,
        z: f64,
        band_m: f64,
        best: usize,
        needed: usize,
    },

    #[error("quaternion {order} {values:?} is invalid: {reason}")]
    InvalidQuaternion {
        order: &'static str,
        values: [f64; 4],
        reason: &'static str,
    },

    #[error("translation {values:?} is not finite")]
    InvalidTranslation { values: [f64; 3] },

    #[error("4x4 matrix is not a rigid transform: {reason}")]
    NotRigid { reason: String },

    #[error("look-at is degenerate: {reason}")]
    DegenerateLookAt { reason: &'static str },

    #[error("calibration needs at least 3 correspondences, got {count}")]
    TooFewCorrespondences { count: usize },

    #[error("correspondence {index} has a non-finite {side} point {point:?}")]
    NonFiniteCorrespondence {
        index: usize,
        side: &'static str,
        point: [f64; 3],
    },

    #[error(
        "the {side} points are degenerate ({what}): spread ratio {ratio:e} across their principal axes; a rigid transform needs 3 non-collinear points"
    )]
    DegenerateCorrespondences {
        side: &'static str,
        what: &'static str,
        ratio: f64,
    },

    #[error("singular value decomposition did not converge")]
    SvdNoConvergence,

    #[error("heatmap logit at row {row}, col {col} is {value}: grasp weights need finite logits")]
    HeatmapNotFinite { row: u32, col: u32, value: f32 },

    #[error("grasp option {name} = {value} is invalid: it {reason}")]
    InvalidGraspOption {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },

    #[error(
        "no valid depth at the grasp point's pixel (col {col}, row {row}) nor within {search_px} pixels of it"
    )]
    NoDepthAtGraspPoint { col: u32, row: u32, search_px: u32 },

    #[error(
        "no support surface around the grasp point's pixel (col {col}, row {row}): only {points} valid points within {radius_m} m and below the point"
    )]
    NoSupportSurface {
        col: u32,
        row: u32,
        points: usize,
        radius_m: f64,
    },

    #[error(
        "no object at the grasp point's pixel (col {col}, row {row}): the support is at z = {support_z_m} m, the pixel stands {height_at_pixel_m} m above it and the highest reading within {search_px} pixels {highest_nearby_m} m, none more than {min_object_height_m} m"
    )]
    NoObjectAtGraspPoint {
        col: u32,
        row: u32,
        support_z_m: f64,
        height_at_pixel_m: f64,
        highest_nearby_m: f64,
        search_px: u32,
        min_object_height_m: f64,
    },

    #[error(
        "only {count} object points within {local_radius_m} m of the grasp point; at least {min} are needed"
    )]
    TooFewGraspPoints {
        count: usize,
        min: usize,
        local_radius_m: f64,
    },

    #[error(
        "the heatmap keeps only {kept} of the {local} object points near the grasp point (relative weight >= {threshold}); at least {min} are needed"
    )]
    HeatmapMissesObject {
        kept: usize,
        local: usize,
        threshold: f64,
        min: usize,
    },

    #[error(
        "the object is {width_m} m wide across the jaws, wider than the maximum opening {max_opening_m} m"
    )]
    ObjectTooWide { width_m: f64, max_opening_m: f64 },
}

/// Result alias of this crate.
pub type Result<T, E = GeometryError> = std::result::Result<T, E>;
