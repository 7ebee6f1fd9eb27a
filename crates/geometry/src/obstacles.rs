//! A collision world built from what the robot sees: oriented boxes in the
//! robot frame from one depth image, the camera intrinsics and T_r<-c.
//!
//! Why from depth: a motion planner needs obstacles, but an honest executor
//! may not read the simulator's object poses. Everything here uses only the
//! sensor: the depth image is lifted to robot-frame points (every `stride`-th
//! pixel, inside a [`WorkspaceCrop`]), the support (the table, the dominant
//! horizontal surface) is found as the densest thin horizontal slab, and the
//! points standing more than `min_height_m` above it are grouped on a 2D
//! occupancy grid (8-connected cells) into objects, each wrapped in a
//! yaw-only [`ObstacleBox`] that reaches down to the support.
//!
//! Limits, by construction:
//! - The camera sees each object from one side, so its far side is hidden.
//!   For boxes the top face is seen whole from above and the footprint is
//!   right, but a rounded or overhanging object (a mug, a bowl) is cut short
//!   on the far side. [`ObstacleOptions::occlusion_extension_m`] grows every
//!   box away from the camera by a fixed amount when a planner wants margin.
//! - The support is assumed horizontal in the robot frame (z up). A tilted
//!   table spreads over many height bins and may be missed or cut.
//! - Objects closer than about one grid cell merge into one box; an object
//!   whose ground-plane sample spacing exceeds the cell (far away, a coarse
//!   image or a large stride) may split into several boxes. Keep `cell_m`
//!   above depth x stride / f / sin(elevation).
//! - Whatever else stands on the support inside the crop (the robot's own
//!   gripper, a cable) is an obstacle too: crop it out or filter by
//!   [`ObstacleBox::contains_point`].

use glam::{DQuat, DVec2, DVec3, Vec3};
use serde::Serialize;

use crate::camera::PinholeCamera;
use crate::depth::{DepthData, DepthRange, DepthView};
use crate::error::{GeometryError, Result};
use crate::lift::check_sizes;
use crate::transform::RigidTransform;

/// The robust extent of a cluster along an axis: the 1st to the 99th
/// percentile, so a few stray points (depth noise at object edges) do not
/// inflate a box.
const LOW_QUANTILE: f64 = 0.01;
const HIGH_QUANTILE: f64 = 0.99;

/// Height histogram bin for the support search (1 mm, coarser only when the
/// crop is taller than 65 m).
const SUPPORT_BIN_M: f64 = 1e-3;
const MAX_SUPPORT_BINS: f64 = 65_536.0;
/// The support median is taken over at most about this many slab heights.
const SUPPORT_MEDIAN_POINTS: usize = 4096;

/// The most occupancy-grid cells a crop may need (`cell_m` too small for the
/// crop otherwise): 2^24 cells, 64 MiB of labels.
pub const MAX_GRID_CELLS: usize = 1 << 24;

/// The yaw sweep evaluates at most this many points per cluster, its
/// refinement at most the second number; the final extents use all of them.
const YAW_SWEEP_POINTS: usize = 256;
const YAW_REFINE_POINTS: usize = 2048;
/// Points within this of a cluster's top height are its top face, which
/// gives the yaw when it holds enough points (at least this many and a tenth
/// of the cluster): fewer pin a rectangle less well than the whole cluster.
const TOP_BAND_M: f64 = 0.004;
const TOP_FACE_MIN_POINTS: usize = 100;
/// Coarse yaw steps over [0, pi/2) before the golden-section refinement.
const YAW_COARSE_STEPS: usize = 30;
const YAW_REFINE_ITERATIONS: usize = 14;

/// The part of the robot frame obstacles are looked for in: an axis-aligned
/// box, metres, inclusive. It keeps the floor, the walls and the robot's
/// base out of the collision world.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WorkspaceCrop {
    min: DVec3,
    max: DVec3,
}

impl Default for WorkspaceCrop {
    /// x 0.0..0.7, y -0.4..0.4, z -0.1..0.4: a tabletop in front of a small
    /// arm (the WidowX of SimplerEnv's Bridge scenes).
    fn default() -> Self {
        Self {
            min: DVec3::new(0.0, -0.4, -0.1),
            max: DVec3::new(0.7, 0.4, 0.4),
        }
    }
}

impl WorkspaceCrop {
    /// The box `[min, max]`; every bound finite and min < max on every axis.
    ///
    /// ```
    /// use pvla_geometry::WorkspaceCrop;
    /// use pvla_geometry::glam::DVec3;
    /// let crop = WorkspaceCrop::new(DVec3::new(0.0, -0.3, -0.05), DVec3::new(0.6, 0.3, 0.3)).unwrap();
    /// assert!(crop.contains(DVec3::new(0.3, 0.0, 0.0)));
    /// let err = WorkspaceCrop::new(DVec3::ZERO, DVec3::new(1.0, 0.0, 1.0)).unwrap_err();
    /// assert!(err.to_string().contains("y range [0, 0]"), "{err}");
    /// ```
    pub fn new(min: DVec3, max: DVec3) -> Result<Self> {
        for (axis, lo, hi) in [
            ('x', min.x, max.x),
            ('y', min.y, max.y),
            ('z', min.z, max.z),
        ] {
            let reason = if !lo.is_finite() || !hi.is_finite() {
                Some("bounds must be finite")
            } else if lo >= hi {
                Some("min must be less than max")
            } else {
                None
            };
            if let Some(reason) = reason {
                return Err(GeometryError::InvalidWorkspaceCrop {
                    axis,
                    min: lo,
                    max: hi,
                    reason,
                });
            }
        }
        Ok(Self { min, max })
    }

    pub fn min(&self) -> DVec3 {
        self.min
    }

    pub fn max(&self) -> DVec3 {
        self.max
    }

    /// Whether `point` lies inside (bounds included).
    pub fn contains(&self, point: DVec3) -> bool {
        point.cmpge(self.min).all() && point.cmple(self.max).all()
    }
}

/// How [`obstacles_from_depth`] samples, segments and pads. Fields are
/// public for struct-update syntax (`..Default::default()`) and checked on
/// every call; a bad one is an [`GeometryError::InvalidObstacleOption`]
/// naming it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ObstacleOptions {
    /// Lift every `stride`-th pixel in both directions (>= 1). 2 at 640x480
    /// keeps about 2 mm between samples on a table 0.5 m away, four times
    /// fewer points than the full image.
    pub stride: u32,
    /// Only points inside this robot-frame box count.
    pub crop: WorkspaceCrop,
    /// Depths trusted from the sensor; the rest are holes.
    pub depth_range: DepthRange,
    /// Points this far above the support (metres, > 0) are object points;
    /// below it they are the support or its noise. 5 mm is several sigma of
    /// a good depth sensor at tabletop range.
    pub min_height_m: f64,
    /// Side of an occupancy-grid cell in xy (metres, > 0). Objects closer
    /// than about one cell merge; it must exceed the ground-plane spacing
    /// of the samples or objects split (see the module docs).
    pub cell_m: f64,
    /// Clusters with fewer points are dropped as noise (>= 1).
    pub min_points: usize,
    /// Added to every side of an object box and to its top (metres, >= 0).
    pub padding_m: f64,
    /// Grows each object box away from the camera in xy by this much
    /// (metres, >= 0), split over its two axes by how they face the view
    /// direction: the far side is hidden from the camera and can only be
    /// under-estimated. 0 adds nothing.
    pub occlusion_extension_m: f64,
    /// Half-thickness of the slab the support height is estimated in
    /// (metres, > 0): points within +-band of it are the support.
    pub support_band_m: f64,
    /// Thickness of the support box below its top face (metres, > 0).
    pub support_thickness_m: f64,
    /// The support slab must hold at least this many points (>= 1).
    pub min_support_points: usize,
}

impl Default for ObstacleOptions {
    fn default() -> Self {
        Self {
            stride: 2,
            crop: WorkspaceCrop::default(),
            depth_range: DepthRange::new(0.05, 5.0).expect("a constant valid range"),
            min_height_m: 0.005,
            cell_m: 0.005,
            min_points: 15,
            padding_m: 0.005,
            occlusion_extension_m: 0.0,
            support_band_m: 0.003,
            support_thickness_m: 0.02,
            min_support_points: 50,
        }
    }
}

impl ObstacleOptions {
    /// Checks every field (the crop and the depth range are valid by
    /// construction) and that the occupancy grid fits [`MAX_GRID_CELLS`].
    pub fn validate(&self) -> Result<()> {
        let bad = |name, value: f64, reason| {
            Err(GeometryError::InvalidObstacleOption {
                name,
                value,
                reason,
            })
        };
        if self.stride == 0 {
            return bad("stride", 0.0, "it must be at least 1");
        }
        for (name, value) in [
            ("min_points", self.min_points),
            ("min_support_points", self.min_support_points),
        ] {
            if value == 0 {
                return bad(name, 0.0, "it must be at least 1");
            }
        }
        for (name, value) in [
            ("min_height_m", self.min_height_m),
            ("cell_m", self.cell_m),
            ("support_band_m", self.support_band_m),
            ("support_thickness_m", self.support_thickness_m),
        ] {
            if !value.is_finite() || value <= 0.0 {
                return bad(name, value, "it must be positive and finite");
            }
        }
        for (name, value) in [
            ("padding_m", self.padding_m),
            ("occlusion_extension_m", self.occlusion_extension_m),
        ] {
            if !value.is_finite() || value < 0.0 {
                return bad(name, value, "it must be non-negative and finite");
            }
        }
        let (nx, ny) = self.grid_size();
        if nx * ny > MAX_GRID_CELLS as f64 {
            return bad(
                "cell_m",
                self.cell_m,
                "the crop would need more than MAX_GRID_CELLS occupancy cells",
            );
        }
        Ok(())
    }

    /// Occupancy-grid columns (x) and rows (y), as f64 so a tiny cell cannot
    /// overflow before it is rejected.
    fn grid_size(&self) -> (f64, f64) {
        let span = self.crop.max - self.crop.min;
        (
            (span.x / self.cell_m).floor() + 1.0,
            (span.y / self.cell_m).floor() + 1.0,
        )
    }
}

/// An oriented box in the robot frame, rotated about z only.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObstacleBox {
    /// `"support"` or `"depth/<i>"` (objects in sorted order).
    pub name: String,
    /// Centre, robot frame, metres.
    pub center: DVec3,
    /// Half sizes along the box's own axes, metres (padding included). For
    /// objects, x is the longer footprint side.
    pub half_extents: DVec3,
    /// Box frame to robot frame: a rotation about z by the yaw.
    pub rotation: DQuat,
    /// How many lifted points the box was built from.
    pub points: usize,
}

impl ObstacleBox {
    /// Whether a robot-frame point lies inside the box grown by `margin`
    /// metres on every side (a negative margin shrinks it). A planner uses it
    /// to leave out the obstacle it is about to grasp.
    ///
    /// ```
    /// use pvla_geometry::ObstacleBox;
    /// use pvla_geometry::glam::{DQuat, DVec3};
    /// let b = ObstacleBox {
    ///     name: "depth/0".into(),
    ///     center: DVec3::new(0.3, 0.0, 0.02),
    ///     half_extents: DVec3::new(0.04, 0.01, 0.02),
    ///     rotation: DQuat::from_rotation_z(std::f64::consts::FRAC_PI_2),
    ///     points: 100,
    /// };
    /// // Rotated by 90 degrees: long along robot y.
    /// assert!(b.contains_point(DVec3::new(0.3, 0.035, 0.02), 0.0));
    /// assert!(!b.contains_point(DVec3::new(0.335, 0.0, 0.02), 0.0));
    /// assert!(b.contains_point(DVec3::new(0.335, 0.0, 0.02), 0.03));
    /// ```
    pub fn contains_point(&self, point: DVec3, margin: f64) -> bool {
        let local = self.rotation.inverse() * (point - self.center);
        local
            .abs()
            .cmple(self.half_extents + DVec3::splat(margin))
            .all()
    }

    /// The rotation about z, radians in (-pi, pi].
    pub fn yaw(&self) -> f64 {
        let x = self.rotation * DVec3::X;
        x.y.atan2(x.x)
    }

    /// Height of the top face, robot frame.
    pub fn top_z(&self) -> f64 {
        self.center.z + self.half_extents.z
    }
}

/// The collision world of one depth image.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DepthObstacles {
    /// Estimated height of the support surface (robot frame, metres).
    pub support_z: f64,
    /// The support as a thin box, top face at `support_z`, covering the
    /// crop's xy range; named `"support"`.
    pub support: ObstacleBox,
    /// Objects on the support, sorted by centre x then y, named
    /// `"depth/0"`, `"depth/1"`, ... in that order.
    pub objects: Vec<ObstacleBox>,
}

impl DepthObstacles {
    /// The support, then the objects.
    pub fn boxes(&self) -> impl Iterator<Item = &ObstacleBox> {
        std::iter::once(&self.support).chain(&self.objects)
    }
}

/// Builds obstacles from a depth image, the camera intrinsics and the camera
/// pose T_r<-c (OpenCV camera axes, robot frame z up).
///
/// Steps: lift every `stride`-th valid pixel and keep those in the crop;
/// the support height is the centre of the densest `+-support_band_m` slab
/// of a 1 mm height histogram, refined twice by the median of the points in
/// the slab around it; points more than `min_height_m` above it are binned
/// in an xy grid of `cell_m` cells whose 8-connected components are the
/// objects (fewer than `min_points` points: dropped). Each object's yaw is
/// the one that minimises the area of its robust (1 %-99 %) footprint,
/// searched from the principal axes of its xy points and a coarse sweep;
/// the box spans those percentiles plus `padding_m` in xy and the support
/// up to the 99th height percentile plus `padding_m` in z.
///
/// Why not the principal axes alone: side faces seen from one side put
/// their points on two edges of the footprint and tilt the covariance, and
/// a square footprint has no principal axis at all; the smallest enclosing
/// rectangle is the footprint of a box at any aspect ratio.
///
/// Errors: a bad option, a depth image of another size than the camera,
/// no valid depth inside the crop ([`GeometryError::NoDepthInCrop`], with
/// the counts), or no support ([`GeometryError::NoSupportPlane`]).
///
/// ```
/// use pvla_geometry::glam::DVec3;
/// use pvla_geometry::{obstacles_from_depth, DepthView, ObstacleOptions, PinholeCamera, RigidTransform};
/// // A camera 0.5 m above the table at (0.3, 0, 0), looking straight down;
/// // a 5 cm tall block fills a 24x24 pixel square in the middle.
/// let camera = PinholeCamera::new(128, 96, 120.0, 120.0, 63.5, 47.5).unwrap();
/// let robot_from_camera =
///     RigidTransform::look_at(DVec3::new(0.3, 0.0, 0.5), DVec3::new(0.3, 0.0, 0.0), DVec3::X).unwrap();
/// let mut depth = vec![0.5f32; 128 * 96];
/// for row in 36..60 {
///     for col in 52..76 {
///         depth[row * 128 + col] = 0.45;
///     }
/// }
/// let view = DepthView::metres(128, 96, &depth).unwrap();
/// let options = ObstacleOptions { stride: 1, ..Default::default() };
/// let world = obstacles_from_depth(&view, &camera, &robot_from_camera, &options).unwrap();
/// assert!(world.support_z.abs() < 1e-3);
/// assert_eq!(world.objects.len(), 1);
/// let block = &world.objects[0];
/// assert_eq!(block.name, "depth/0");
/// assert!(block.contains_point(DVec3::new(0.3, 0.0, 0.025), 0.0));
/// assert!((block.top_z() - (0.05 + options.padding_m)).abs() < 1e-3);
/// ```
pub fn obstacles_from_depth(
    depth: &DepthView<'_>,
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    options: &ObstacleOptions,
) -> Result<DepthObstacles> {
    options.validate()?;
    check_sizes(depth, camera)?;
    let sampled = lift_cropped(depth, camera, robot_from_camera, options);
    if sampled.points.is_empty() {
        return Err(GeometryError::NoDepthInCrop {
            read: sampled.read,
            valid: sampled.valid,
            stride: options.stride,
        });
    }
    let (support_z, support_points) = estimate_support(&sampled.points, options)?;

    let camera_xy = robot_from_camera.translation().truncate();
    let mut objects: Vec<ObstacleBox> = clusters(&sampled.points, support_z, options)
        .iter()
        .map(|cluster| fit_box(cluster, support_z, camera_xy, options))
        .collect();
    objects.sort_by(|a, b| {
        a.center
            .x
            .total_cmp(&b.center.x)
            .then(a.center.y.total_cmp(&b.center.y))
    });
    for (i, object) in objects.iter_mut().enumerate() {
        object.name = format!("depth/{i}");
    }

    let (lo, hi) = (options.crop.min, options.crop.max);
    let thickness = options.support_thickness_m;
    let support = ObstacleBox {
        name: "support".to_owned(),
        center: DVec3::new(
            (lo.x + hi.x) / 2.0,
            (lo.y + hi.y) / 2.0,
            support_z - thickness / 2.0,
        ),
        half_extents: DVec3::new((hi.x - lo.x) / 2.0, (hi.y - lo.y) / 2.0, thickness / 2.0),
        rotation: DQuat::IDENTITY,
        points: support_points,
    };
    Ok(DepthObstacles {
        support_z,
        support,
        objects,
    })
}

/// The cropped robot-frame points and what it took to get them.
struct Sampled {
    points: Vec<Vec3>,
    /// Pixels looked at (after the stride).
    read: usize,
    /// Of those, the ones with a valid depth.
    valid: usize,
}

/// Lifts every `stride`-th pixel in f32, as [`crate::lift_depth_image`]
/// does (column terms once per image, row terms once per row), keeping the
/// points inside the crop.
fn lift_cropped(
    depth: &DepthView<'_>,
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    options: &ObstacleOptions,
) -> Sampled {
    let stride = options.stride as usize;
    let rotation = robot_from_camera.rotation_matrix();
    let (ex, ey, ez) = (
        rotation.x_axis.as_vec3(),
        rotation.y_axis.as_vec3(),
        rotation.z_axis.as_vec3(),
    );
    let columns: Vec<(usize, Vec3)> = (0..camera.width() as usize)
        .step_by(stride)
        .map(|u| (u, ex * ((u as f64 - camera.cx()) / camera.fx()) as f32))
        .collect();
    let range = options.depth_range;
    // Valid iff lo <= d <= hi, as in the batch lift: NaN, 0 and negatives fail.
    let lo = if range.min_m() > 0.0 {
        range.min_m() as f32
    } else {
        f32::from_bits(1)
    };
    let hi = (range.max_m() as f32).min(f32::MAX);
    let frame = SampleFrame {
        columns: &columns,
        width: camera.width() as usize,
        stride,
        ey,
        ez,
        translation: robot_from_camera.translation().as_vec3(),
        cy: camera.cy(),
        fy: camera.fy(),
        lo,
        hi,
        crop_min: options.crop.min.as_vec3(),
        crop_max: options.crop.max.as_vec3(),
    };
    match depth.data() {
        DepthData::Metres(values) => frame.sample(values, |d| d),
        DepthData::Scaled {
            values,
            metres_per_unit,
        } => {
            let scale = metres_per_unit as f32;
            frame.sample(values, |raw| f32::from(raw) * scale)
        }
    }
}

struct SampleFrame<'a> {
    /// (column, a_u R e_x) for the sampled columns.
    columns: &'a [(usize, Vec3)],
    width: usize,
    stride: usize,
    ey: Vec3,
    ez: Vec3,
    translation: Vec3,
    cy: f64,
    fy: f64,
    lo: f32,
    hi: f32,
    crop_min: Vec3,
    crop_max: Vec3,
}

impl SampleFrame<'_> {
    fn sample<T: Copy>(&self, values: &[T], to_metres: impl Fn(T) -> f32) -> Sampled {
        let mut points = Vec::with_capacity(values.len().div_ceil(self.stride * self.stride));
        let (mut read, mut valid) = (0usize, 0usize);
        for (row, depths) in values
            .chunks_exact(self.width)
            .enumerate()
            .step_by(self.stride)
        {
            let b = ((row as f64 - self.cy) / self.fy) as f32;
            let row_term = self.ey * b + self.ez;
            read += self.columns.len();
            for &(col, column_term) in self.columns {
                let d = to_metres(depths[col]);
                if !(d >= self.lo && d <= self.hi) {
                    continue;
                }
                valid += 1;
                let p = (column_term + row_term) * d + self.translation;
                if p.cmpge(self.crop_min).all() && p.cmple(self.crop_max).all() {
                    points.push(p);
                }
            }
        }
        Sampled {
            points,
            read,
            valid,
        }
    }
}

/// The support height and how many points lie within the band around it.
fn estimate_support(points: &[Vec3], options: &ObstacleOptions) -> Result<(f64, usize)> {
    let z_lo = options.crop.min.z;
    let span = options.crop.max.z - z_lo;
    let bin = SUPPORT_BIN_M.max(span / MAX_SUPPORT_BINS);
    let bins = (span / bin).floor() as usize + 1;
    let mut histogram = vec![0usize; bins];
    for p in points {
        let i = ((f64::from(p.z) - z_lo) / bin).floor().max(0.0) as usize;
        histogram[i.min(bins - 1)] += 1;
    }
    // The densest window of +-band: a sliding sum over the histogram. Ties
    // go to the lowest window, so the result does not depend on anything
    // but the points.
    let half = (options.support_band_m / bin).round() as usize;
    let window = |i: usize| -> usize {
        histogram[i.saturating_sub(half)..=(i + half).min(bins - 1)]
            .iter()
            .sum()
    };
    let (mut best_bin, mut best) = (0usize, window(0));
    let mut running = best;
    for i in 1..bins {
        // Slide: add the bin entering on the right, drop the one leaving.
        if i + half < bins {
            running += histogram[i + half];
        }
        if i > half {
            running -= histogram[i - half - 1];
        }
        if running > best {
            (best_bin, best) = (i, running);
        }
    }
    let mut z = z_lo + (best_bin as f64 + 0.5) * bin;
    let band = options.support_band_m;
    // The median of a deterministic subsample of the slab: a few thousand
    // heights pin it to well under the sensor noise at a fraction of the
    // cost of selecting among all of them.
    let step = best.div_ceil(SUPPORT_MEDIAN_POINTS).max(1);
    let mut heights = Vec::with_capacity(best.min(SUPPORT_MEDIAN_POINTS) + 1);
    let mut count = 0;
    for _ in 0..2 {
        heights.clear();
        count = 0;
        for h in points.iter().map(|p| f64::from(p.z)) {
            if (h - z).abs() <= band {
                if count % step == 0 {
                    heights.push(h);
                }
                count += 1;
            }
        }
        if count == 0 {
            break;
        }
        z = median(&mut heights);
    }
    if count < options.min_support_points {
        return Err(GeometryError::NoSupportPlane {
            points: points.len(),
            z,
            band_m: band,
            best: count,
            needed: options.min_support_points,
        });
    }
    Ok((z, count))
}

/// The object points grouped by 8-connected occupancy cells, clusters of at
/// least `min_points`, in the order of their first cell (row-major in y, x).
fn clusters(points: &[Vec3], support_z: f64, options: &ObstacleOptions) -> Vec<Vec<Vec3>> {
    let threshold = support_z + options.min_height_m;
    let (nx, ny) = options.grid_size();
    let (nx, ny) = (nx as usize, ny as usize);
    let (x0, y0, cell) = (options.crop.min.x, options.crop.min.y, options.cell_m);
    let cell_of = |p: &Vec3| -> usize {
        let i = (((f64::from(p.x) - x0) / cell).floor().max(0.0) as usize).min(nx - 1);
        let j = (((f64::from(p.y) - y0) / cell).floor().max(0.0) as usize).min(ny - 1);
        j * nx + i
    };
    let objects: Vec<(usize, Vec3)> = points
        .iter()
        .filter(|p| f64::from(p.z) > threshold)
        .map(|p| (cell_of(p), *p))
        .collect();
    if objects.is_empty() {
        return Vec::new();
    }

    // Occupancy, then labels by flood fill in row-major order.
    const EMPTY: u32 = u32::MAX;
    const UNLABELLED: u32 = u32::MAX - 1;
    let mut labels = vec![EMPTY; nx * ny];
    for &(c, _) in &objects {
        labels[c] = UNLABELLED;
    }
    let mut next = 0u32;
    let mut stack = Vec::new();
    for start in 0..labels.len() {
        if labels[start] != UNLABELLED {
            continue;
        }
        labels[start] = next;
        stack.push(start);
        while let Some(c) = stack.pop() {
            let (i, j) = ((c % nx) as isize, (c / nx) as isize);
            for dj in -1..=1 {
                for di in -1..=1 {
                    let (a, b) = (i + di, j + dj);
                    if a < 0 || b < 0 || a >= nx as isize || b >= ny as isize {
                        continue;
                    }
                    let n = b as usize * nx + a as usize;
                    if labels[n] == UNLABELLED {
                        labels[n] = next;
                        stack.push(n);
                    }
                }
            }
        }
        next += 1;
    }

    let mut groups: Vec<Vec<Vec3>> = vec![Vec::new(); next as usize];
    for &(c, p) in &objects {
        groups[labels[c] as usize].push(p);
    }
    groups.retain(|g| g.len() >= options.min_points);
    groups
}

/// The yaw-only box of one cluster (named later, after sorting).
fn fit_box(
    cluster: &[Vec3],
    support_z: f64,
    camera_xy: DVec2,
    options: &ObstacleOptions,
) -> ObstacleBox {
    let xy: Vec<DVec2> = cluster
        .iter()
        .map(|p| DVec2::new(f64::from(p.x), f64::from(p.y)))
        .collect();
    let mut scratch: Vec<f64> = cluster.iter().map(|p| f64::from(p.z)).collect();
    let top = quantile(&mut scratch, HIGH_QUANTILE);

    // The yaw from the top face when there is one: side faces seen from
    // one side pile their points on the near edges, and depth noise spreads
    // them along the view direction, which tilts the smallest rectangle.
    let top_xy: Vec<DVec2> = cluster
        .iter()
        .zip(&xy)
        .filter(|(p, _)| f64::from(p.z) >= top - TOP_BAND_M)
        .map(|(_, q)| *q)
        .collect();
    let enough = TOP_FACE_MIN_POINTS.max(cluster.len() / 10);
    let yaw_points = if top_xy.len() >= enough { &top_xy } else { &xy };
    let yaw = footprint_yaw(yaw_points, &mut scratch);

    // Canonical: x along the longer side, yaw in (-pi/2, pi/2].
    let mut footprint = Footprint::at(&xy, yaw, &mut scratch);
    let mut yaw = yaw;
    if footprint.v.1 - footprint.v.0 > footprint.u.1 - footprint.u.0 {
        yaw += std::f64::consts::FRAC_PI_2;
    }
    yaw = wrap_half_turn(yaw);
    footprint = Footprint::at(&xy, yaw, &mut scratch);

    let axis_u = DVec2::from_angle(yaw);
    let axis_v = axis_u.perp();
    let pad = options.padding_m;
    let mut center_xy = axis_u * ((footprint.u.0 + footprint.u.1) / 2.0)
        + axis_v * ((footprint.v.0 + footprint.v.1) / 2.0);
    let mut half_xy = DVec2::new(
        (footprint.u.1 - footprint.u.0) / 2.0 + pad,
        (footprint.v.1 - footprint.v.0) / 2.0 + pad,
    );

    // Grow away from the camera: along each axis by the share of the view
    // direction it carries, on the far side only.
    let extension = options.occlusion_extension_m;
    if extension > 0.0 {
        let view = (center_xy - camera_xy).normalize_or_zero();
        for (k, axis) in [axis_u, axis_v].into_iter().enumerate() {
            let along = view.dot(axis);
            let grow = extension * along.abs();
            half_xy[k] += grow / 2.0;
            center_xy += axis * (along.signum() * grow / 2.0);
        }
    }

    let top = top + pad;
    ObstacleBox {
        name: String::new(),
        center: DVec3::new(center_xy.x, center_xy.y, (support_z + top) / 2.0),
        half_extents: DVec3::new(half_xy.x, half_xy.y, (top - support_z) / 2.0),
        rotation: DQuat::from_rotation_z(yaw),
        points: cluster.len(),
    }
}

/// Robust extents (low, high percentile) of points projected on the axes u
/// = (cos yaw, sin yaw) and v = u rotated by +90 degrees.
struct Footprint {
    u: (f64, f64),
    v: (f64, f64),
}

impl Footprint {
    fn at(xy: &[DVec2], yaw: f64, scratch: &mut Vec<f64>) -> Self {
        let u = DVec2::from_angle(yaw);
        let v = u.perp();
        scratch.clear();
        scratch.extend(xy.iter().map(|p| p.dot(u)));
        let ru = quantile_range(scratch);
        scratch.clear();
        scratch.extend(xy.iter().map(|p| p.dot(v)));
        let rv = quantile_range(scratch);
        Self { u: ru, v: rv }
    }

    fn area(&self) -> f64 {
        (self.u.1 - self.u.0) * (self.v.1 - self.v.0)
    }
}

/// The yaw in [0, pi/2) (plus the principal-axes angle as a candidate)
/// whose robust footprint rectangle has the least area.
fn footprint_yaw(xy: &[DVec2], scratch: &mut Vec<f64>) -> f64 {
    // Deterministic subsamples keep the search cheap on big clusters: a
    // small one for the sweep, a larger one for the refinement.
    let subsample = |most: usize| -> Vec<DVec2> {
        let step = xy.len().div_ceil(most).max(1);
        xy.iter().step_by(step).copied().collect()
    };
    let (sweep, fine) = (subsample(YAW_SWEEP_POINTS), subsample(YAW_REFINE_POINTS));
    let area =
        |set: &[DVec2], yaw: f64, scratch: &mut Vec<f64>| Footprint::at(set, yaw, scratch).area();

    let quarter = std::f64::consts::FRAC_PI_2;
    let coarse = quarter / YAW_COARSE_STEPS as f64;
    let start = principal_yaw(&sweep).rem_euclid(quarter);
    let mut best = (start, area(&sweep, start, scratch));
    for k in 0..YAW_COARSE_STEPS {
        let yaw = k as f64 * coarse;
        let a = area(&sweep, yaw, scratch);
        if a < best.1 {
            best = (yaw, a);
        }
    }
    // Golden-section search on the bracket around the best sweep angle.
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    let (mut lo, mut hi) = (best.0 - coarse, best.0 + coarse);
    let mut a = hi - ratio * (hi - lo);
    let mut b = lo + ratio * (hi - lo);
    let (mut fa, mut fb) = (area(&fine, a, scratch), area(&fine, b, scratch));
    for _ in 0..YAW_REFINE_ITERATIONS {
        if fa <= fb {
            hi = b;
            (b, fb) = (a, fa);
            a = hi - ratio * (hi - lo);
            fa = area(&fine, a, scratch);
        } else {
            lo = a;
            (a, fa) = (b, fb);
            b = lo + ratio * (hi - lo);
            fb = area(&fine, b, scratch);
        }
    }
    let (yaw, refined) = if fa <= fb { (a, fa) } else { (b, fb) };
    if refined <= area(&fine, best.0, scratch) {
        yaw
    } else {
        best.0
    }
}

/// The angle of the major principal axis of the points' 2x2 covariance.
fn principal_yaw(xy: &[DVec2]) -> f64 {
    let n = xy.len() as f64;
    let mean = xy.iter().copied().sum::<DVec2>() / n;
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for p in xy {
        let d = *p - mean;
        sxx += d.x * d.x;
        syy += d.y * d.y;
        sxy += d.x * d.y;
    }
    0.5 * (2.0 * sxy).atan2(sxx - syy)
}

/// `yaw` wrapped into (-pi/2, pi/2]: a box turned by half a turn is the
/// same box.
fn wrap_half_turn(yaw: f64) -> f64 {
    let pi = std::f64::consts::PI;
    let w = yaw.rem_euclid(pi);
    if w > pi / 2.0 { w - pi } else { w }
}

/// The value at quantile `q` (the element of rank floor(q (n - 1)) for
/// q <= 0.5, ceil otherwise: outward, so a robust box errs larger). `values`
/// is reordered; it must not be empty.
fn quantile(values: &mut [f64], q: f64) -> f64 {
    let r = q * (values.len() - 1) as f64;
    let rank = if q <= 0.5 { r.floor() } else { r.ceil() } as usize;
    *values.select_nth_unstable_by(rank, f64::total_cmp).1
}

/// The low and high robust quantiles in one pass: the high one is selected
/// among the elements the first selection left above the low rank.
fn quantile_range(values: &mut [f64]) -> (f64, f64) {
    let last = (values.len() - 1) as f64;
    let low_rank = (LOW_QUANTILE * last).floor() as usize;
    let high_rank = (HIGH_QUANTILE * last).ceil() as usize;
    let (_, &mut low, above) = values.select_nth_unstable_by(low_rank, f64::total_cmp);
    let high = if high_rank > low_rank {
        *above
            .select_nth_unstable_by(high_rank - low_rank - 1, f64::total_cmp)
            .1
    } else {
        low
    };
    (low, high)
}

/// The median (mean of the middle two for an even count); reorders `values`.
fn median(values: &mut [f64]) -> f64 {
    let n = values.len();
    let (_, &mut upper, _) = values.select_nth_unstable_by(n / 2, f64::total_cmp);
    if n % 2 == 1 {
        upper
    } else {
        let lower = values[..n / 2].iter().copied().fold(f64::MIN, f64::max);
        (lower + upper) / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_and_median() {
        let mut v: Vec<f64> = (0..101).map(f64::from).rev().collect();
        assert_eq!(quantile(&mut v, 0.01), 1.0);
        assert_eq!(quantile(&mut v, 0.99), 99.0);
        assert_eq!(median(&mut v), 50.0);
        let mut even = vec![4.0, 1.0, 3.0, 2.0];
        assert_eq!(median(&mut even), 2.5);
        let mut one = vec![7.0];
        assert_eq!(quantile_range(&mut one), (7.0, 7.0));
        // The one-pass range agrees with two separate selections.
        for n in [2usize, 3, 50, 101, 257] {
            let values: Vec<f64> = (0..n).map(|i| ((i * 7919) % 1009) as f64).collect();
            let (mut a, mut b, mut c) = (values.clone(), values.clone(), values);
            let expected = (
                quantile(&mut a, LOW_QUANTILE),
                quantile(&mut b, HIGH_QUANTILE),
            );
            assert_eq!(quantile_range(&mut c), expected, "n = {n}");
        }
    }

    #[test]
    fn wrap_and_principal_axis() {
        let pi = std::f64::consts::PI;
        assert!((wrap_half_turn(pi) - 0.0).abs() < 1e-12);
        assert!((wrap_half_turn(0.75 * pi) + 0.25 * pi).abs() < 1e-12);
        assert!((wrap_half_turn(pi / 2.0) - pi / 2.0).abs() < 1e-12);
        let axis = DVec2::from_angle(0.3);
        let line: Vec<DVec2> = (-10..=10)
            .map(|k| axis * f64::from(k) + axis.perp() * 0.1 * f64::from(k % 2))
            .collect();
        assert!((principal_yaw(&line) - 0.3).abs() < 0.02);
    }

    #[test]
    fn min_area_yaw_of_a_square_grid() {
        // A square footprint has no principal axis; the smallest enclosing
        // rectangle still finds its sides.
        let yaw = 0.4;
        let (u, v) = (DVec2::from_angle(yaw), DVec2::from_angle(yaw).perp());
        let xy: Vec<DVec2> = (0..20)
            .flat_map(|i| (0..20).map(move |j| u * f64::from(i) + v * f64::from(j)))
            .collect();
        let found = footprint_yaw(&xy, &mut Vec::new());
        let diff = (found - yaw).rem_euclid(std::f64::consts::FRAC_PI_2);
        assert!(
            diff.min(std::f64::consts::FRAC_PI_2 - diff) < 0.01,
            "{found}"
        );
    }
}
