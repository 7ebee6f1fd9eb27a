//! A top-down parallel-jaw grasp from what the robot sees: a depth image, the
//! camera, its pose in the robot frame and the PICK contact point a head
//! predicted (optionally with its OFG heatmap).
//!
//! The contact point alone says *where* to pinch, not *how*: the executor
//! also needs the closing direction (across the narrow side of the part
//! under the point), the jaw opening and the height. [`compute_grasp`]
//! measures them from the depth around the point:
//!
//! 1. **Window.** Only the pixels that can lie within
//!    [`GraspOptions::support_radius_m`] of the point are lifted: the radius
//!    is projected to a pixel window with the depth at the point, so a
//!    640x480 image of a table at ~0.45 m costs about 100 000 lifts, not
//!    300 000 (about 1.5 ms in all, release build).
//! 2. **Support plane.** The table height is not given. The z values of the
//!    lifted points (every other pixel each way) within the radius (in
//!    xy), from
//!    [`GraspOptions::max_object_height_m`] below the point under the target
//!    up to that point, go into a 2 mm histogram; the
//!    support is the *lowest* level holding at least half as many points as
//!    the fullest level (so a large object top does not win over the table,
//!    and a few stray readings below the table do not either). A plane
//!    z = a x + b y + c is fitted by least squares to the points within
//!    [`GraspOptions::min_object_height_m`] of that level, twice (the second
//!    time around the first plane), which absorbs a slightly tilted table or
//!    calibration. A degenerate fit or one tilted by more than
//!    [`MAX_SUPPORT_TILT_RAD`] is replaced by the horizontal plane at the
//!    inliers' median height: the support is assumed roughly horizontal.
//! 3. **Seed.** The pixel under the point must stand more than
//!    `min_object_height_m` above the plane; if it does not (the point fell
//!    just off an edge, or on a hole), the nearest such pixel within
//!    [`GraspOptions::seed_search_px`] pixels is the seed. None: the error
//!    [`GeometryError::NoObjectAtGraspPoint`] with the heights found.
//! 4. **Segment.** Flood fill (8-connected) from the seed over pixels above
//!    the support whose depth differs from their neighbour's by at most
//!    [`GraspOptions::max_depth_step_m`]: the object under the point, not
//!    its neighbours.
//! 5. **Local part.** Only the segment's points within
//!    [`GraspOptions::local_radius_m`] (in xy) of the seed's point are used,
//!    so a long object (a spoon) gives the axis of the part at the contact,
//!    not of the whole object.
//! 6. **Axes.** The 2x2 covariance of their xy *footprint* (the points are
//!    binned into xy cells of 1.5 pixels at the point's depth and each
//!    occupied cell counts once, so the sides facing the camera do not
//!    outweigh the top; weighted by the heatmap when one is given, see
//!    [`GraspOptions::heatmap_threshold`]) has a major axis (along the part)
//!    and a minor axis; the jaws close along the minor axis.
//! 7. **Width and centre.** The extent of the local points along the closing
//!    axis, between the [`GraspOptions::width_percentile`] and
//!    1 - `width_percentile` quantiles, is the visible width; the pinch is
//!    centred across the closing axis at the middle of the *ridge* (the
//!    points near the top, [`GraspOptions::ridge_fraction`], on a 2 cm strip
//!    across the jaws: the top is seen whole, the sides only from the
//!    camera's; the whole extent's middle without a ridge), the width is the visible
//!    extent mirrored about it (the hidden far side is taken to mirror the
//!    seen near side), and the pinch stays
//!    where the seed is along the major axis. Steps 5-7 run three times, the
//!    disc recentred each time at the pinch found by the previous pass: a
//!    disc around a point near a corner clips the part asymmetrically and
//!    tilts the axis; recentred across the jaws, the clipped part is
//!    symmetric about the part's centre line again. The disc never moves
//!    along the part, so a long object still gives its local axis.
//!
//!    **Compact objects** (step 7b). When the whole segment's footprint is
//!    no wider than [`GraspOptions::compact_extent_m`] in any direction (a
//!    block that fits between the jaws whichever way it is turned), the
//!    pinch goes to the middle of its top face, along the part as well as
//!    across it: the contact point's offset along a small block would
//!    otherwise be carried into the release (a stacked block lands that far
//!    off the one below). [`compact_top_centre`] measures the same centre
//!    for a PLACE point.
//! 8. **Height.** The top is the [`GraspOptions::top_percentile`] quantile of
//!    the local points' heights above the plane. The pinch goes
//!    `grasp_height_fraction` (half) of the way up, but no deeper than
//!    `max_grasp_depth_m` below the top, at least `min_grasp_height_m` above
//!    the support, and never above the top.
//!
//!    **Width at the pads** (step 8b, when [`GraspOptions::pad_reach_m`]
//!    is finite). The width of step 7 is measured again on the local
//!    points no lower than `pad_reach_m` below the pinch, about the same
//!    centre: what the jaws close on. A part that falls away below its top
//!    (a bowl's rim, its inner wall seen sloping to the floor) is then as
//!    wide as its top, not as the slope; a box's vertical sides give the
//!    same width either way. The jaws' limit is checked on this width.
//! 9. **Hand clearance** (when [`GraspOptions::hand_half_length_m`] is not
//!    0). The hand above the fingers is a box around the pinch,
//!    `hand_half_length_m` along the closing axis and `hand_half_width_m`
//!    across it, from `hand_height_m` above the pinch up. When at least
//!    `min_points` window points that are not the object stand in it (a
//!    tall neighbour beside a flat box), the pinch slides along the part,
//!    in 5 mm steps and no nearer than 1 cm to the part's ends, to the
//!    nearest place where fewer do, or the part is turned
//!    (the jaws close along it) when it fits between them whole and that
//!    clears the hand; with neither, the grasp stays as it was, and
//!    `hand_blocked_points` says how many points are in the hand's way.
//! 10. **Footprint centre.** The middle of the whole segment's robust
//!     extents along x and y (the [`GraspOptions::width_percentile`]
//!     quantiles): where a symmetric object's centre is whatever side of it
//!     the pinch is on (a bowl held by its rim). The near sides the camera
//!     sees and the tops lie over the footprint, so the hidden far sides do
//!     not move it. A segment that reaches the window's edge inside the
//!     image, or would grow past the support radius, is cut there, and its
//!     centre is not known: `None`
//!     ([`GraspOptions::support_radius_m`] must reach past the object's far
//!     side from the point). One cut by the image's edge is measured as far
//!     as it is seen (a bowl at the edge of the view is placed by the part
//!     the camera shows).
//!
//! The grasp is top-down: the gripper approaches along -z and the jaws
//! close horizontally. Depth readings that are 0, NaN, infinite or outside
//! [`GraspOptions::depth_range`] are no reading; they are skipped, never
//! replaced.

use glam::{DVec2, DVec3, Vec3};

use crate::camera::PinholeCamera;
use crate::depth::{DepthData, DepthRange, DepthView};
use crate::error::{GeometryError, Result};
use crate::pixel::{NormalizedPoint, check_size};
use crate::transform::RigidTransform;

/// A support plane tilted more than this (10 degrees) is not believed; the
/// horizontal plane at the inliers' median height is used instead.
pub const MAX_SUPPORT_TILT_RAD: f64 = 10.0 * std::f64::consts::PI / 180.0;

/// Height histogram bin of the support estimate, metres.
const SUPPORT_BIN_M: f64 = 0.002;

/// At most this many histogram bins; a larger z spread widens the bins.
const MAX_SUPPORT_BINS: usize = 4096;

/// Passes of steps 5-7: the first disc is centred on the seed, the next
/// ones on the middle of the extent across the jaws found by the previous.
const LOCAL_ITERATIONS: usize = 3;
/// Half-width (m) along the part of the strip across the jaws whose ridge
/// centres the pinch: about a pad's half-width, so a neighbouring part (a
/// spoon's bowl) stays out of it.
const RIDGE_STRIP_HALF_M: f64 = 0.01;

/// An OFG heatmap of logits over the whole image, validated: every logit
/// finite, `width * height` of them, row-major.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspHeatmap<'a> {
    logits: &'a [f32],
    width: u32,
    height: u32,
    max_logit: f32,
}

impl<'a> GraspHeatmap<'a> {
    /// A heatmap of `width` x `height` logits (row-major, covering the whole
    /// image, any resolution). NaN or an infinity is an error naming the
    /// cell: the weights exp(logit - max) need finite logits.
    ///
    /// ```
    /// use pvla_geometry::GraspHeatmap;
    /// assert!(GraspHeatmap::new(&[0.0, 1.0, 2.0, 3.0], 2, 2).is_ok());
    /// assert!(GraspHeatmap::new(&[0.0, f32::NAN, 2.0, 3.0], 2, 2).is_err());
    /// assert!(GraspHeatmap::new(&[0.0; 3], 2, 2).is_err());
    /// ```
    pub fn new(logits: &'a [f32], width: u32, height: u32) -> Result<Self> {
        check_size("heatmap", width, height, 1)?;
        let expected = width as usize * height as usize;
        if logits.len() != expected {
            return Err(GeometryError::HeatmapShape {
                width,
                height,
                expected,
                actual: logits.len(),
            });
        }
        let mut max_logit = f32::NEG_INFINITY;
        for (index, &value) in logits.iter().enumerate() {
            if !value.is_finite() {
                return Err(GeometryError::HeatmapNotFinite {
                    row: (index / width as usize) as u32,
                    col: (index % width as usize) as u32,
                    value,
                });
            }
            max_logit = max_logit.max(value);
        }
        Ok(Self {
            logits,
            width,
            height,
            max_logit,
        })
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// exp(logit - max logit) of the cell covering image pixel (col, row) of
    /// an `image_width` x `image_height` image: 1 at the peak, in (0, 1]
    /// elsewhere. The cell is the nearest under the same corner-centred
    /// mapping as [`crate::pixel`] (normalized coordinates are shared).
    fn relative_weight(&self, col: u32, row: u32, image_width: u32, image_height: u32) -> f32 {
        let cell = |p: u32, image_side: u32, side: u32| -> usize {
            if image_side < 2 || side < 2 {
                return 0;
            }
            let x = f64::from(p) / f64::from(image_side - 1);
            ((x * f64::from(side - 1)).round() as usize).min(side as usize - 1)
        };
        let j = cell(col, image_width, self.width);
        let i = cell(row, image_height, self.height);
        (self.logits[i * self.width as usize + j] - self.max_logit).exp()
    }
}

/// What to grasp: the PICK contact point and, optionally, its heatmap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspTarget<'a> {
    pub point: NormalizedPoint,
    pub heatmap: Option<GraspHeatmap<'a>>,
}

impl<'a> GraspTarget<'a> {
    /// A target at normalized (x, y) (each in \[0, 1\]; outside the image is
    /// an error) without a heatmap.
    ///
    /// ```
    /// use pvla_geometry::GraspTarget;
    /// assert!(GraspTarget::at(0.5, 0.6).is_ok());
    /// assert!(GraspTarget::at(1.2, 0.6).is_err());
    /// ```
    pub fn at(x: f64, y: f64) -> Result<Self> {
        Ok(Self::new(NormalizedPoint::new(x, y)?))
    }

    pub fn new(point: NormalizedPoint) -> Self {
        Self {
            point,
            heatmap: None,
        }
    }

    /// The same target weighted by `heatmap` (see [`GraspOptions::heatmap_threshold`]).
    pub fn with_heatmap(self, heatmap: GraspHeatmap<'a>) -> Self {
        Self {
            heatmap: Some(heatmap),
            ..self
        }
    }
}

/// The knobs of [`compute_grasp`]; [`Default`] documents the values tuned
/// for the WidowX 250s on a SimplerEnv-like tabletop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspOptions {
    /// Radius (xy, metres) around the point in which the support plane is
    /// estimated and the object may extend. Default 0.12 m: wide enough that
    /// the table dominates next to any graspable object.
    pub support_radius_m: f64,
    /// A pixel belongs to an object when it stands more than this above the
    /// support plane. Default 0.004 m: above depth noise, below the flattest
    /// objects (a spoon handle is ~1 cm).
    pub min_object_height_m: f64,
    /// The tallest object: the support is looked for at most this far below
    /// the point under the target (never above it), so the floor seen past
    /// a table's edge, or a taller neighbour, cannot pass for the support.
    /// Default 0.25 m.
    pub max_object_height_m: f64,
    /// Radius (xy, metres) around the contact of the part whose axis and
    /// width are measured. Default 0.035 m: a jaw-sized neighbourhood, so a
    /// spoon gives its handle's axis, not the whole spoon's.
    pub local_radius_m: f64,
    /// Widest jaw opening, metres. Default 0.052 m (WidowX 250s: pads at
    /// +-0.026 m). A wider object is an error.
    pub max_opening_m: f64,
    /// Added to the measured width for the jaw opening (capped at the
    /// maximum). Default 0.012 m: 6 mm of clearance per side for the
    /// approach.
    pub opening_margin_m: f64,
    /// The pinch goes this fraction of the object's height above the
    /// support. Default 0.5 (halfway up).
    pub grasp_height_fraction: f64,
    /// ... but at least this above the support, so the pads do not scrape
    /// the table. Default 0.002 m.
    pub min_grasp_height_m: f64,
    /// ... and no deeper than this below the top (how far the pads reach
    /// down past the top of a tall object). Default 0.04 m.
    pub max_grasp_depth_m: f64,
    /// Largest depth step between neighbouring pixels of one object.
    /// Default 0.01 m: a top face seen at 45 degrees steps ~1 mm per pixel;
    /// a jump to a different object or the table behind is larger.
    pub max_depth_step_m: f64,
    /// How far (pixels) from the target pixel a seed above the support is
    /// looked for. Default 4.
    pub seed_search_px: u32,
    /// Lower quantile of the extent across the jaws (the upper one is
    /// 1 - this). Default 0.01: robust to a few stray points, shrinks a
    /// uniform extent by only 2 %.
    pub width_percentile: f64,
    /// Quantile of the heights that is the object's top. Default 0.98.
    pub top_percentile: f64,
    /// Fewest local points to estimate an axis from. Default 10.
    pub min_points: usize,
    /// The *ridge*: the local points within this fraction of the object's
    /// height below its top (at least 3 mm). The camera sees an object from
    /// one side, so its far side is hidden and the visible extent is lopsided
    /// toward the camera; the top (a box's face, a rounded object's crest) is
    /// seen whole and is centred on the part. On the strip across the jaws
    /// at the pinch, the centre comes from the ridge when it has
    /// `min_points` points, and the width is the visible extent mirrored
    /// about that centre. Default 0.2 (on a round
    /// crest, surface tilted up to 37 degrees: seen from a camera 45 degrees up).
    pub ridge_fraction: f64,
    /// With a heatmap, a local point weighs exp(logit - max logit) of its
    /// cell in the axis covariance, and points below this relative weight
    /// are left out of it (the width and height use all local points).
    /// Default 0.1 (logits within ln 10 of the peak).
    pub heatmap_threshold: f64,
    /// An object whose footprint is at most this wide in every direction
    /// is *compact* (module docs, step 7b): pinched at the middle of its top,
    /// and the target of [`compact_top_centre`]. Default 0.05 m: about the
    /// jaw opening, so a 3 cm block (4.2 cm across its diagonal) is compact,
    /// a carrot, a spoon, an eggplant, a plate or a towel is not.
    pub compact_extent_m: f64,
    /// How far below the pinch the finger pads reach, metres (module docs,
    /// step 8b): the width is measured on the local points no lower than
    /// this below the pinch, what the jaws close on. A bowl's inner wall,
    /// seen falling away below its rim, then does not widen the rim into a
    /// 6 cm part. Default infinite: every local point counts (the WidowX
    /// pipelines' grasps).
    pub pad_reach_m: f64,
    /// Half the hand's length along the closing axis, metres (step 9);
    /// 0 (the default) checks no clearance. The Panda's hand: 0.1.
    pub hand_half_length_m: f64,
    /// Half the hand's width across the closing axis, metres (step 9).
    /// Default 0.032 (the Panda's hand).
    pub hand_half_width_m: f64,
    /// Height of the hand's underside above the pinch point, metres (step
    /// 9): the fingers' length below it. Default 0.031 (the Panda's).
    pub hand_height_m: f64,
    /// Depth readings outside this range are no reading.
    /// Default \[0.05, 10\] m.
    pub depth_range: DepthRange,
}

impl Default for GraspOptions {
    fn default() -> Self {
        Self {
            support_radius_m: 0.12,
            min_object_height_m: 0.004,
            max_object_height_m: 0.25,
            local_radius_m: 0.035,
            max_opening_m: 0.052,
            opening_margin_m: 0.012,
            grasp_height_fraction: 0.5,
            min_grasp_height_m: 0.002,
            max_grasp_depth_m: 0.04,
            max_depth_step_m: 0.01,
            seed_search_px: 4,
            width_percentile: 0.01,
            top_percentile: 0.98,
            min_points: 10,
            ridge_fraction: 0.2,
            heatmap_threshold: 0.1,
            compact_extent_m: 0.05,
            pad_reach_m: f64::INFINITY,
            hand_half_length_m: 0.0,
            hand_half_width_m: 0.032,
            hand_height_m: 0.031,
            depth_range: DepthRange::new(0.05, 10.0).expect("a constant valid range"),
        }
    }
}

impl GraspOptions {
    /// Checks every field: lengths positive and finite (margins and minimum
    /// heights may be 0), fractions in their ranges, at least 3 points.
    ///
    /// ```
    /// use pvla_geometry::GraspOptions;
    /// assert!(GraspOptions::default().validate().is_ok());
    /// let bad = GraspOptions { local_radius_m: -0.01, ..GraspOptions::default() };
    /// assert!(bad.validate().unwrap_err().to_string().contains("local_radius_m"));
    /// ```
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("support_radius_m", self.support_radius_m),
            ("min_object_height_m", self.min_object_height_m),
            ("max_object_height_m", self.max_object_height_m),
            ("local_radius_m", self.local_radius_m),
            ("max_opening_m", self.max_opening_m),
            ("max_grasp_depth_m", self.max_grasp_depth_m),
            ("max_depth_step_m", self.max_depth_step_m),
            ("compact_extent_m", self.compact_extent_m),
        ];
        for (name, value) in positive {
            if !value.is_finite() || value <= 0.0 {
                return Err(bad_option(name, value, "must be positive and finite"));
            }
        }
        let non_negative = [
            ("opening_margin_m", self.opening_margin_m),
            ("min_grasp_height_m", self.min_grasp_height_m),
            ("hand_half_length_m", self.hand_half_length_m),
            ("hand_half_width_m", self.hand_half_width_m),
            ("hand_height_m", self.hand_height_m),
        ];
        for (name, value) in non_negative {
            if !value.is_finite() || value < 0.0 {
                return Err(bad_option(name, value, "must be non-negative and finite"));
            }
        }
        if self.pad_reach_m.is_nan() || self.pad_reach_m < 0.0 {
            return Err(bad_option(
                "pad_reach_m",
                self.pad_reach_m,
                "must be non-negative (infinite: every point counts)",
            ));
        }
        let fractions = [
            (
                "grasp_height_fraction",
                self.grasp_height_fraction,
                0.0,
                1.0,
                "must be in (0, 1]",
            ),
            (
                "top_percentile",
                self.top_percentile,
                0.5,
                1.0,
                "must be in (0.5, 1]",
            ),
            (
                "ridge_fraction",
                self.ridge_fraction,
                0.0,
                1.0,
                "must be in (0, 1]",
            ),
            (
                "heatmap_threshold",
                self.heatmap_threshold,
                0.0,
                1.0,
                "must be in (0, 1]",
            ),
        ];
        for (name, value, lo, hi, reason) in fractions {
            // `!(a > lo && a <= hi)` also rejects NaN.
            if !(value > lo && value <= hi) {
                return Err(bad_option(name, value, reason));
            }
        }
        if !(0.0..0.25).contains(&self.width_percentile) {
            return Err(bad_option(
                "width_percentile",
                self.width_percentile,
                "must be in [0, 0.25)",
            ));
        }
        if self.local_radius_m > self.support_radius_m {
            return Err(bad_option(
                "local_radius_m",
                self.local_radius_m,
                "must not exceed support_radius_m",
            ));
        }
        if self.max_object_height_m <= self.min_object_height_m {
            return Err(bad_option(
                "max_object_height_m",
                self.max_object_height_m,
                "must exceed min_object_height_m",
            ));
        }
        if self.min_points < 3 {
            return Err(bad_option(
                "min_points",
                self.min_points as f64,
                "must be at least 3",
            ));
        }
        Ok(())
    }
}

fn bad_option(name: &'static str, value: f64, reason: &'static str) -> GeometryError {
    GeometryError::InvalidGraspOption {
        name,
        value,
        reason,
    }
}

/// A top-down parallel-jaw grasp in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspPose {
    /// Where the pads' midpoint goes: centred across the jaws, at the
    /// contact along the part (at the middle of the top for a compact
    /// object, module docs step 7b), at the grasp height. Metres.
    pub position: DVec3,
    /// The horizontal unit direction the jaws close along,
    /// (-sin yaw, cos yaw, 0).
    pub closing_axis: DVec3,
    /// The gripper yaw about +z, in (-pi/2, pi/2] (a parallel gripper turned
    /// by pi is the same grasp). Yaw 0 closes along the robot's y axis.
    pub yaw_rad: f64,
    /// The object's extent along the closing axis (robust quantiles), metres.
    pub object_width_m: f64,
    /// The jaw opening to approach with: width + margin, capped at the
    /// maximum opening. Metres.
    pub opening_m: f64,
    /// The support plane's height under the pinch, metres.
    pub support_z_m: f64,
    /// The object's top (robust maximum) above that point, metres.
    pub top_z_m: f64,
    /// `top_z_m - support_z_m`.
    pub object_height_m: f64,
    /// Local points the axis, width and height came from.
    pub points_used: usize,
    /// Pixels in the whole segmented object.
    pub segment_points: usize,
    /// Minor over major eigenvalue of the xy covariance, in \[0, 1\]: near 0
    /// the part is clearly elongated, near 1 (a square or round top) the
    /// axis is ambiguous (the yaw is still valid, any is as good).
    pub eigenvalue_ratio: f64,
    /// The seed pixel (col, row): the target pixel or the nearest pixel
    /// above the support.
    pub seed_pixel: (u32, u32),
    /// Points not of the object in the hand's way at the final pinch (step
    /// 9; 0 when the clearance is not checked or was found).
    pub hand_blocked_points: usize,
    /// The middle of the object's footprint in xy (step 10), metres: what
    /// a placement puts over its target when the pinch is off the object's
    /// centre. `None` when the segment is cut by the window's or the
    /// image's edge.
    pub footprint_centre: Option<DVec2>,
}

/// The grasp for `target` (see the module docs for the method).
///
/// Errors: the depth image and camera differ in size
/// ([`GeometryError::DepthCameraSizeMismatch`]), invalid options, no valid
/// depth near the target pixel ([`GeometryError::NoDepthAtGraspPoint`]),
/// no support surface in the radius ([`GeometryError::NoSupportSurface`]),
/// nothing above the support under the point
/// ([`GeometryError::NoObjectAtGraspPoint`]), too few points
/// ([`GeometryError::TooFewGraspPoints`]), an object wider than the jaws
/// ([`GeometryError::ObjectTooWide`]), a heatmap that misses the object
/// ([`GeometryError::HeatmapMissesObject`]).
///
/// ```
/// use glam::DVec3;
/// use pvla_geometry::{compute_grasp, CameraPreset, DepthView, GraspOptions, GraspTarget};
///
/// // The SimplerEnv camera over a table at z = 0 with a 4 x 2 x 3 cm block
/// // at (0.3, 0.05), long side along robot x.
/// let preset = CameraPreset::simpler_env_3rd_view();
/// let (cam, t) = (preset.camera, preset.robot_from_camera);
/// let (w, h) = (cam.width(), cam.height());
/// let mut depth = vec![0.0f32; (w * h) as usize];
/// let lo = DVec3::new(0.28, 0.04, 0.0);
/// let hi = DVec3::new(0.32, 0.06, 0.03);
/// for v in 0..h {
///     for u in 0..w {
///         let ray = t.transform_vector(DVec3::new(
///             (f64::from(u) - cam.cx()) / cam.fx(),
///             (f64::from(v) - cam.cy()) / cam.fy(),
///             1.0,
///         ));
///         let o = t.translation();
///         // Ray against the box (slabs), then the table plane.
///         let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
///         for k in 0..3 {
///             let (a, b) = ((lo[k] - o[k]) / ray[k], (hi[k] - o[k]) / ray[k]);
///             t0 = t0.max(a.min(b));
///             t1 = t1.min(a.max(b));
///         }
///         let d = if t0 <= t1 { t0 } else if ray.z < 0.0 { -o.z / ray.z } else { 0.0 };
///         depth[(v * w + u) as usize] = d as f32;
///     }
/// }
/// let view = DepthView::metres(w, h, &depth).unwrap();
/// let top = cam.project(t.inverse().transform_point(DVec3::new(0.3, 0.05, 0.03))).unwrap();
/// let target = GraspTarget::new(top.to_normalized(w, h).unwrap());
/// let grasp = compute_grasp(&view, &cam, &t, &target, &GraspOptions::default()).unwrap();
/// // The jaws close across the 2 cm side (along y: yaw 0), halfway up.
/// assert!(grasp.yaw_rad.abs() < 0.05, "{grasp:?}");
/// assert!((grasp.object_width_m - 0.02).abs() < 0.003);
/// assert!((grasp.position - DVec3::new(0.3, 0.05, 0.015)).length() < 0.004);
/// assert!(grasp.support_z_m.abs() < 0.002);
/// ```
pub fn compute_grasp(
    depth: &DepthView<'_>,
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    target: &GraspTarget<'_>,
    options: &GraspOptions,
) -> Result<GraspPose> {
    let (width, height) = (camera.width(), camera.height());
    let Segmented {
        window,
        heights,
        plane,
        seed,
        segment,
        segment_cut,
        d0,
    } = Segmented::at(depth, camera, robot_from_camera, target.point, options)?;

    // 5.-7. The local part, its axes, width and centre, recentred across
    // the jaws (see the module docs).
    let seed_point = window.points[window.index(seed.0, seed.1)];
    let seed_xy = DVec2::new(seed_point.x.into(), seed_point.y.into());
    // Footprint cells of 1.5 pixels at the seed's depth: every cell of a top
    // face seen at 45 degrees is hit, none is much finer than a pixel.
    let cell_m = 1.5 * d0 / camera.fx().min(camera.fy());
    let fit = LocalFit::around(
        &window,
        &segment,
        &heights,
        seed_xy,
        cell_m,
        (target, (width, height)),
        options,
    )?;
    // 7b. A compact object is pinched at the middle of its top.
    let pinch_xy = compact_top(&window, &segment, &heights, options)
        .map_or(fit.disc_centre, |(centre, _)| centre);

    // 8. Heights.
    let mut local_heights: Vec<f64> = fit.local.iter().map(|&k| f64::from(heights[k])).collect();
    let object_height_m = quantile(&mut local_heights, options.top_percentile).max(0.0);
    let grasp_height = (object_height_m * options.grasp_height_fraction)
        .max(object_height_m - options.max_grasp_depth_m)
        .max(options.min_grasp_height_m)
        .min(object_height_m);
    let support_z_m = plane.z_at(pinch_xy.x, pinch_xy.y);

    let object_width_m = fit.width_at_pads(&window, &heights, grasp_height, seed_xy, options);
    if object_width_m > options.max_opening_m {
        return Err(GeometryError::ObjectTooWide {
            width_m: object_width_m,
            max_opening_m: options.max_opening_m,
        });
    }

    // 9. The hand's clearance.
    let pinch_z = support_z_m + grasp_height;
    let cleared = HandClearance::of(
        &window,
        &segment,
        pinch_z,
        Jaws {
            pinch_xy,
            closing: fit.closing,
            width_m: object_width_m,
        },
        options,
    );
    let (yaw, closing) = half_turn_yaw(cleared.jaws.closing);

    // 10. The footprint's middle, if the whole footprint is in the window.
    let footprint_centre = (!segment_cut).then(|| footprint_middle(&window, &segment, options));

    let object_width_m = cleared.jaws.width_m;
    Ok(GraspPose {
        position: cleared.jaws.pinch_xy.extend(pinch_z),
        closing_axis: closing.extend(0.0),
        yaw_rad: yaw,
        object_width_m,
        opening_m: (object_width_m + options.opening_margin_m).min(options.max_opening_m),
        support_z_m,
        top_z_m: support_z_m + object_height_m,
        object_height_m,
        points_used: fit.local.len(),
        segment_points: segment.len(),
        eigenvalue_ratio: fit.eigenvalue_ratio,
        seed_pixel: seed,
        hand_blocked_points: cleared.blocked_points,
        footprint_centre,
    })
}

/// Steps 5-7: the local part around the pinch, its closing axis, width and
/// centre across the jaws, refit [`LOCAL_ITERATIONS`] times about the
/// recentred disc.
struct LocalFit {
    local: Vec<usize>,
    closing: DVec2,
    eigenvalue_ratio: f64,
    width_m: f64,
    /// The middle across the jaws, from the seed along `closing`.
    middle: f64,
    disc_centre: DVec2,
}

impl LocalFit {
    fn around(
        window: &Window,
        segment: &[usize],
        heights: &[f32],
        seed_xy: DVec2,
        cell_m: f64,
        (target, image_size): (&GraspTarget<'_>, (u32, u32)),
        options: &GraspOptions,
    ) -> Result<LocalFit> {
        let mut disc_centre = seed_xy;
        let mut part = None;
        for _ in 0..LOCAL_ITERATIONS {
            let local = local_part(window, segment, disc_centre, options)?;
            let weights = heatmap_weights(window, &local, target, image_size, options)?;
            let (major, eigenvalue_ratio) = principal_axis(
                window,
                &local,
                &weights,
                disc_centre,
                options.local_radius_m,
                cell_m,
            );
            let closing = major.perp();
            let xy = |k: usize| {
                let p = window.points[k];
                DVec2::new(p.x.into(), p.y.into()) - seed_xy
            };
            let (lo, hi) = robust_extent(window, &local, seed_xy, closing, options);
            // The ridge on the strip across the jaws at the pinch.
            let along_pinch = (disc_centre - seed_xy).dot(major);
            let strip: Vec<usize> = local
                .iter()
                .copied()
                .filter(|&k| (xy(k).dot(major) - along_pinch).abs() <= RIDGE_STRIP_HALF_M)
                .collect();
            let (ridge, _) = ridge_of(&strip, heights, options);
            let (middle, width) = if ridge.len() >= options.min_points {
                let (crest_lo, crest_hi) = robust_extent(window, &ridge, seed_xy, closing, options);
                let middle = (crest_lo + crest_hi) / 2.0;
                (middle, 2.0 * (middle - lo).max(hi - middle))
            } else {
                ((lo + hi) / 2.0, hi - lo)
            };
            disc_centre = seed_xy + major * along_pinch + closing * middle;
            part = Some((local, closing, eigenvalue_ratio, width, middle));
        }
        let (local, closing, eigenvalue_ratio, width_m, middle) =
            part.expect("at least one iteration");
        Ok(LocalFit {
            local,
            closing,
            eigenvalue_ratio,
            width_m,
            middle,
            disc_centre,
        })
    }

    /// 8b. The width where the pads close: the local points they reach at
    /// `grasp_height`, mirrored about the same middle as in step 7 (the
    /// fit's own width when too few are reached).
    fn width_at_pads(
        &self,
        window: &Window,
        heights: &[f32],
        grasp_height: f64,
        seed_xy: DVec2,
        options: &GraspOptions,
    ) -> f64 {
        let floor = grasp_height - options.pad_reach_m;
        let at_pads = options.pad_reach_m.is_finite().then(|| {
            self.local
                .iter()
                .copied()
                .filter(|&k| f64::from(heights[k]) >= floor)
                .collect::<Vec<usize>>()
        });
        match at_pads {
            Some(points) if points.len() >= options.min_points => {
                let (lo, hi) = robust_extent(window, &points, seed_xy, self.closing, options);
                2.0 * (self.middle - lo).max(hi - self.middle)
            }
            _ => self.width_m,
        }
    }
}

/// Where the jaws close: the pinch in xy, the closing axis, the width
/// between the pads.
#[derive(Debug, Clone, Copy)]
struct Jaws {
    pinch_xy: DVec2,
    closing: DVec2,
    width_m: f64,
}

/// Step 9: the jaws after making room for the hand, and how many segment
/// points still block it.
struct HandClearance {
    jaws: Jaws,
    blocked_points: usize,
}

impl HandClearance {
    /// A hand blocked at `jaws` slides along the closing axis's normal, or
    /// else turns to close across the other axis when the object fits the
    /// opening that way and the hand is free there.
    fn of(
        window: &Window,
        segment: &[usize],
        pinch_z: f64,
        jaws: Jaws,
        options: &GraspOptions,
    ) -> HandClearance {
        let mut cleared = HandClearance {
            jaws,
            blocked_points: 0,
        };
        if options.hand_half_length_m <= 0.0 {
            return cleared;
        }
        let hand = Hand::new(window, segment, pinch_z + options.hand_height_m, options);
        cleared.blocked_points = hand.blocked(jaws.pinch_xy, jaws.closing);
        if cleared.blocked_points < options.min_points {
            return cleared;
        }
        let major = jaws.closing.perp();
        if let Some(moved) = hand.slide(segment, jaws.pinch_xy, jaws.closing, major) {
            cleared.jaws.pinch_xy = moved;
            cleared.blocked_points = 0;
        } else if let (lo, hi) = hand.extent(segment, jaws.pinch_xy, major)
            && hi - lo <= options.max_opening_m
            && hand.blocked(jaws.pinch_xy, major) < options.min_points
        {
            cleared.jaws.closing = major;
            cleared.jaws.width_m = hi - lo;
            cleared.blocked_points = 0;
        }
        cleared
    }
}

/// The yaw of closing axis `closing` in (-pi/2, pi/2], and the axis
/// recomputed from it so both agree.
fn half_turn_yaw(closing: DVec2) -> (f64, DVec2) {
    let mut yaw = f64::atan2(-closing.x, closing.y);
    if yaw <= -std::f64::consts::FRAC_PI_2 {
        yaw += std::f64::consts::PI;
    } else if yaw > std::f64::consts::FRAC_PI_2 {
        yaw -= std::f64::consts::PI;
    }
    (yaw, DVec2::new(-yaw.sin(), yaw.cos()))
}

/// The robust extent (lo, hi) of window `points` along unit `axis`, measured
/// from `origin` in xy: their [`GraspOptions::width_percentile`] and 1 -
/// `width_percentile` quantiles (steps 7, 7b, 8b, 9 and 10).
fn robust_extent(
    window: &Window,
    points: &[usize],
    origin: DVec2,
    axis: DVec2,
    options: &GraspOptions,
) -> (f64, f64) {
    let mut along: Vec<f64> = points
        .iter()
        .map(|&k| {
            let p = window.points[k];
            (DVec2::new(p.x.into(), p.y.into()) - origin).dot(axis)
        })
        .collect();
    (
        quantile(&mut along, options.width_percentile),
        quantile(&mut along, 1.0 - options.width_percentile),
    )
}

/// The middle of the robust x and y extents of `points` (module docs, steps
/// 7b and 10).
fn footprint_middle(window: &Window, points: &[usize], options: &GraspOptions) -> DVec2 {
    let middle = |axis| {
        let (lo, hi) = robust_extent(window, points, DVec2::ZERO, axis, options);
        (lo + hi) / 2.0
    };
    DVec2::new(middle(DVec2::X), middle(DVec2::Y))
}

/// Slide step of the pinch along the part in step 9, metres.
const HAND_SLIDE_STEP_M: f64 = 0.005;

/// How far inside the part's ends a slid pinch stays (step 9), metres:
/// about a finger pad's half width, so both pads still close on the part.
const PAD_MARGIN_M: f64 = 0.01;

/// The window's points that could touch the hand (step 9): not the
/// object's, and above the hand's underside.
struct Hand<'w> {
    window: &'w Window,
    /// Points of the window standing above the hand's underside, not the object's.
    tall: Vec<DVec2>,
    options: &'w GraspOptions,
}

impl<'w> Hand<'w> {
    fn new(
        window: &'w Window,
        segment: &[usize],
        underside_z: f64,
        options: &'w GraspOptions,
    ) -> Self {
        let mut object = vec![false; window.points.len()];
        for &k in segment {
            object[k] = true;
        }
        let tall = window
            .points
            .iter()
            .zip(&object)
            .filter(|(p, own)| !**own && !p.x.is_nan() && f64::from(p.z) > underside_z)
            .map(|(p, _)| DVec2::new(p.x.into(), p.y.into()))
            .collect();
        Hand {
            window,
            tall,
            options,
        }
    }

    /// How many tall points the hand at `centre`, jaws along `closing`, covers.
    fn blocked(&self, centre: DVec2, closing: DVec2) -> usize {
        let across = closing.perp();
        self.tall
            .iter()
            .filter(|&&p| {
                let d = p - centre;
                d.dot(closing).abs() <= self.options.hand_half_length_m
                    && d.dot(across).abs() <= self.options.hand_half_width_m
            })
            .count()
    }

    /// The segment's robust extent along `axis` through `centre`: (lo, hi).
    fn extent(&self, segment: &[usize], centre: DVec2, axis: DVec2) -> (f64, f64) {
        robust_extent(self.window, segment, centre, axis, self.options)
    }

    /// The nearest pinch along the part (`major`) where the hand is clear,
    /// the pads staying [`PAD_MARGIN_M`] inside the part's ends.
    fn slide(
        &self,
        segment: &[usize],
        pinch: DVec2,
        closing: DVec2,
        major: DVec2,
    ) -> Option<DVec2> {
        let (lo, hi) = self.extent(segment, pinch, major);
        let margin = PAD_MARGIN_M.min((hi - lo) / 2.0);
        let (lo, hi) = (lo + margin, hi - margin);
        let steps = ((hi - lo).max(0.0) / HAND_SLIDE_STEP_M) as i64 + 1;
        (1..=steps)
            .flat_map(|i| [i, -i])
            .map(|i| i as f64 * HAND_SLIDE_STEP_M)
            .filter(|s| (lo..=hi).contains(s))
            .map(|s| pinch + major * s)
            .find(|&c| self.blocked(c, closing) < self.options.min_points)
    }
}

/// Steps 1-4 of the module docs for the object under `point`: the lifted
/// window, the support plane, every window pixel's height above it, the
/// seed and the flood-filled segment.
struct Segmented {
    window: Window,
    heights: Vec<f32>,
    plane: Plane,
    seed: (u32, u32),
    segment: Vec<usize>,
    /// Whether the segment was cut: it reaches the window's edge inside
    /// the image, or a pixel that would join it lies beyond the support
    /// radius.
    segment_cut: bool,
    /// The depth at the point (or the median around it), metres.
    d0: f64,
}

impl Segmented {
    /// [`Segmented::at`], or `None` when the point is on the support itself
    /// (no object stands under it).
    fn on_object(
        depth: &DepthView<'_>,
        camera: &PinholeCamera,
        robot_from_camera: &RigidTransform,
        point: NormalizedPoint,
        options: &GraspOptions,
    ) -> Result<Option<Self>> {
        match Self::at(depth, camera, robot_from_camera, point, options) {
            Ok(s) => Ok(Some(s)),
            Err(GeometryError::NoObjectAtGraspPoint { .. }) => Ok(None),
            Err(e) => Err(e),
        }
    }

    fn at(
        depth: &DepthView<'_>,
        camera: &PinholeCamera,
        robot_from_camera: &RigidTransform,
        point: NormalizedPoint,
        options: &GraspOptions,
    ) -> Result<Self> {
        options.validate()?;
        crate::lift::check_sizes(depth, camera)?;
        let (width, height) = (camera.width(), camera.height());
        let pixel = point.to_pixel(width, height)?;
        let (col, row) = pixel.nearest_pixel(width, height)?;
        let range = options.depth_range;

        // 1. The depth at the point (or the median around it) sizes the window.
        let d0 = seed_depth(depth, col, row, options.seed_search_px, &range)?;
        let half_u = (options.support_radius_m * camera.fx() / d0).ceil() as i64
            + i64::from(options.seed_search_px);
        let half_v = (options.support_radius_m * camera.fy() / d0).ceil() as i64
            + i64::from(options.seed_search_px);
        let c0 = (i64::from(col) - half_u).max(0) as u32;
        let c1 = (i64::from(col) + half_u).min(i64::from(width) - 1) as u32;
        let r0 = (i64::from(row) - half_v).max(0) as u32;
        let r1 = (i64::from(row) + half_v).min(i64::from(height) - 1) as u32;
        let window = Window::lift(depth, camera, robot_from_camera, &range, (c0, c1), (r0, r1));
        let centre = {
            let ray = robot_from_camera.transform_vector(camera.ray(pixel));
            robot_from_camera.translation() + ray * d0
        };
        let centre_xy = centre.truncate();

        // 2. The support plane.
        let plane = support_plane(&window, centre, options, (col, row))?;

        // Heights above the plane (NaN where there is no reading).
        let heights: Vec<f32> = window
            .points
            .iter()
            .map(|p| {
                if p.x.is_nan() {
                    f32::NAN
                } else {
                    (f64::from(p.z) - plane.z_at(p.x.into(), p.y.into())) as f32
                }
            })
            .collect();
        // 3. The seed.
        let seed = find_seed(&window, &heights, (col, row), options, &plane)?;

        // 4. The segment.
        let (segment, segment_cut) =
            flood_fill(&window, &heights, seed, centre_xy, (width, height), options);
        Ok(Self {
            window,
            heights,
            plane,
            seed,
            segment,
            segment_cut,
            d0,
        })
    }
}

/// The middle (xy) of the top face of a compact object and the height of
/// that top above the support (module docs, step 7b), or `None` when the
/// segment's footprint is wider than [`GraspOptions::compact_extent_m`] in
/// some direction.
///
/// The width is measured every 15 degrees between robust quantiles, so a
/// block turned any way is judged by its widest extent (a square's
/// diagonal). Along a diagonal the footprint thins to corners, which the
/// quantiles cut: a square's diagonal reads up to 14 % short, a thin
/// rectangle's length 2 %. The top face is the segment's points within
/// [`GraspOptions::ridge_fraction`] of its height below its top (at least 3
/// mm); its middle is halfway between its robust extremes along x and along
/// y, which is the centre of a face symmetric about its centre (a
/// rectangle, a disc) whatever its turn, and is not pulled towards the side
/// faces the camera sees.
fn compact_top(
    window: &Window,
    segment: &[usize],
    heights: &[f32],
    options: &GraspOptions,
) -> Option<(DVec2, f64)> {
    const DIRECTIONS: usize = 12;
    if segment.len() < options.min_points {
        return None;
    }
    let widest = (0..DIRECTIONS)
        .map(|i| {
            let angle = std::f64::consts::PI * i as f64 / DIRECTIONS as f64;
            let (lo, hi) = robust_extent(
                window,
                segment,
                DVec2::ZERO,
                DVec2::from_angle(angle),
                options,
            );
            hi - lo
        })
        .fold(0.0, f64::max);
    if widest > options.compact_extent_m {
        return None;
    }
    let (top, height) = ridge_of(segment, heights, options);
    if top.len() < options.min_points {
        return None;
    }
    Some((footprint_middle(window, &top, options), height.max(0.0)))
}

/// The centre of the top face of the compact object (module docs, step 7b)
/// under normalized image `point`, in the robot frame at the top's height;
/// `None` when the point is not on an object (it is on the support itself)
/// or the object under it is not compact. A PLACE onto a block (stacking)
/// then releases over the block's middle wherever on its top the head
/// pointed; a PLACE onto a plate, a towel or into a basket keeps its point.
///
/// Errors are those of [`compute_grasp`] before its step 3: no depth near
/// the point, no support, invalid options, sizes that disagree.
pub fn compact_top_centre(
    depth: &DepthView<'_>,
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    point: NormalizedPoint,
    options: &GraspOptions,
) -> Result<Option<DVec3>> {
    let Some(segmented) = Segmented::on_object(depth, camera, robot_from_camera, point, options)?
    else {
        return Ok(None);
    };
    Ok(compact_top(
        &segmented.window,
        &segmented.segment,
        &segmented.heights,
        options,
    )
    .map(|(centre, height)| centre.extend(segmented.plane.z_at(centre.x, centre.y) + height)))
}

/// The middle of the footprint of the object under normalized image
/// `point` (module docs, step 10: halfway between its robust x and y
/// extremes), in the robot frame at the height of the object's top (the
/// [`GraspOptions::top_percentile`] of its heights); `None` when the point
/// is not on an object (it is on the support itself), when the object's
/// footprint is cut (it runs past [`GraspOptions::support_radius_m`] around
/// the point or out of the image: a cabinet, a table's far part), or when
/// fewer than [`GraspOptions::min_points`] pixels were seen of it.
///
/// A PLACE into a container or onto a plate then releases over its middle
/// wherever on it the head pointed: the point a head gives on a basket is
/// on the rim or a wall as often as on the floor, which from a camera 45
/// degrees up is mostly hidden behind the near wall. The middle of what is
/// seen is the container's: its far wall's inner face is seen, its near
/// wall's outer face too, and its walls are thin.
///
/// Errors are those of [`compact_top_centre`].
pub fn footprint_top_centre(
    depth: &DepthView<'_>,
    camera: &PinholeCamera,
    robot_from_camera: &RigidTransform,
    point: NormalizedPoint,
    options: &GraspOptions,
) -> Result<Option<DVec3>> {
    let Some(segmented) = Segmented::on_object(depth, camera, robot_from_camera, point, options)?
    else {
        return Ok(None);
    };
    if segmented.segment_cut || segmented.segment.len() < options.min_points {
        return Ok(None);
    }
    let centre = footprint_middle(&segmented.window, &segmented.segment, options);
    let (_, top) = ridge_of(&segmented.segment, &segmented.heights, options);
    Ok(Some(centre.extend(
        segmented.plane.z_at(centre.x, centre.y) + top.max(0.0),
    )))
}

/// The ridge of `strip`: its points within [`GraspOptions::ridge_fraction`]
/// of the strip's height (at least 3 mm) below its top, and that top (the
/// [`GraspOptions::top_percentile`] quantile of its heights).
fn ridge_of(strip: &[usize], heights: &[f32], options: &GraspOptions) -> (Vec<usize>, f64) {
    if strip.is_empty() {
        return (Vec::new(), 0.0);
    }
    let mut h: Vec<f64> = strip.iter().map(|&k| f64::from(heights[k])).collect();
    let top = quantile(&mut h, options.top_percentile);
    let floor = top - (options.ridge_fraction * top).max(0.003);
    let ridge = strip
        .iter()
        .copied()
        .filter(|&k| f64::from(heights[k]) >= floor)
        .collect();
    (ridge, top)
}

/// The segment's points within the local radius (xy) of `centre`.
fn local_part(
    window: &Window,
    segment: &[usize],
    centre: DVec2,
    options: &GraspOptions,
) -> Result<Vec<usize>> {
    let r2 = options.local_radius_m * options.local_radius_m;
    let local: Vec<usize> = segment
        .iter()
        .copied()
        .filter(|&k| {
            let p = window.points[k];
            (DVec2::new(p.x.into(), p.y.into()) - centre).length_squared() <= r2
        })
        .collect();
    if local.len() < options.min_points {
        return Err(GeometryError::TooFewGraspPoints {
            count: local.len(),
            min: options.min_points,
            local_radius_m: options.local_radius_m,
        });
    }
    Ok(local)
}

/// The axis weight of each local point: 1 without a heatmap; with one,
/// exp(logit - max logit) of its cell, 0 below the threshold. Too few
/// points left is an error, not a silent fall back to equal weights.
fn heatmap_weights(
    window: &Window,
    local: &[usize],
    target: &GraspTarget<'_>,
    (width, height): (u32, u32),
    options: &GraspOptions,
) -> Result<Vec<f64>> {
    let Some(heatmap) = &target.heatmap else {
        return Ok(vec![1.0; local.len()]);
    };
    let weights: Vec<f64> = local
        .iter()
        .map(|&k| {
            let (c, r) = window.pixel(k);
            let w = f64::from(heatmap.relative_weight(c, r, width, height));
            if w >= options.heatmap_threshold {
                w
            } else {
                0.0
            }
        })
        .collect();
    let kept = weights.iter().filter(|&&w| w > 0.0).count();
    if kept < options.min_points {
        return Err(GeometryError::HeatmapMissesObject {
            kept,
            local: local.len(),
            threshold: options.heatmap_threshold,
            min: options.min_points,
        });
    }
    Ok(weights)
}

/// The depth at (col, row) if valid, else the median of the valid readings
/// within `search` pixels; none is an error.
fn seed_depth(
    depth: &DepthView<'_>,
    col: u32,
    row: u32,
    search: u32,
    range: &DepthRange,
) -> Result<f64> {
    if let Ok(d) = range.check(depth.raw_metres(col, row)?) {
        return Ok(d);
    }
    let (c0, c1) = (
        col.saturating_sub(search),
        (col + search).min(depth.width() - 1),
    );
    let (r0, r1) = (
        row.saturating_sub(search),
        (row + search).min(depth.height() - 1),
    );
    let mut valid = Vec::new();
    for r in r0..=r1 {
        for c in c0..=c1 {
            if let Ok(d) = range.check(depth.raw_metres(c, r)?) {
                valid.push(d);
            }
        }
    }
    if valid.is_empty() {
        return Err(GeometryError::NoDepthAtGraspPoint {
            col,
            row,
            search_px: search,
        });
    }
    Ok(quantile(&mut valid, 0.5))
}

/// The lifted pixels of a window: robot-frame points (NaN x where there is
/// no reading) and their z-depths.
struct Window {
    c0: u32,
    r0: u32,
    cols: u32,
    rows: u32,
    points: Vec<Vec3>,
    depths: Vec<f32>,
}

impl Window {
    /// Lifts columns `c0..=c1` of rows `r0..=r1`, with the per-column and
    /// per-row ray terms computed once as in
    /// [`crate::lift::lift_depth_image_into`].
    fn lift(
        depth: &DepthView<'_>,
        camera: &PinholeCamera,
        robot_from_camera: &RigidTransform,
        range: &DepthRange,
        (c0, c1): (u32, u32),
        (r0, r1): (u32, u32),
    ) -> Self {
        let rotation = robot_from_camera.rotation_matrix();
        let (ex, ey, ez) = (
            rotation.x_axis.as_vec3(),
            rotation.y_axis.as_vec3(),
            rotation.z_axis.as_vec3(),
        );
        let translation = robot_from_camera.translation().as_vec3();
        let column_terms: Vec<Vec3> = (c0..=c1)
            .map(|u| ex * ((f64::from(u) - camera.cx()) / camera.fx()) as f32)
            .collect();
        let (cols, rows) = (c1 - c0 + 1, r1 - r0 + 1);
        let n = cols as usize * rows as usize;
        let mut points = Vec::with_capacity(n);
        let mut depths = Vec::with_capacity(n);
        let lo = range.min_m().max(f64::from(f32::MIN_POSITIVE)) as f32;
        let hi = (range.max_m() as f32).min(f32::MAX);
        let width = depth.width() as usize;
        let mut push_row = |row: u32, reading: &dyn Fn(usize) -> f32| {
            let b = ((f64::from(row) - camera.cy()) / camera.fy()) as f32;
            let row_term = ey * b + ez;
            let base = row as usize * width + c0 as usize;
            for (i, &column_term) in column_terms.iter().enumerate() {
                let d = reading(base + i);
                if d >= lo && d <= hi {
                    points.push((column_term + row_term) * d + translation);
                    depths.push(d);
                } else {
                    points.push(Vec3::NAN);
                    depths.push(f32::NAN);
                }
            }
        };
        match depth.data() {
            DepthData::Metres(values) => {
                for row in r0..=r1 {
                    push_row(row, &|i| values[i]);
                }
            }
            DepthData::Scaled {
                values,
                metres_per_unit,
            } => {
                let scale = metres_per_unit as f32;
                for row in r0..=r1 {
                    push_row(row, &|i| f32::from(values[i]) * scale);
                }
            }
        }
        Self {
            c0,
            r0,
            cols,
            rows,
            points,
            depths,
        }
    }

    fn index(&self, col: u32, row: u32) -> usize {
        (row - self.r0) as usize * self.cols as usize + (col - self.c0) as usize
    }

    fn pixel(&self, k: usize) -> (u32, u32) {
        (
            self.c0 + (k % self.cols as usize) as u32,
            self.r0 + (k / self.cols as usize) as u32,
        )
    }

    fn contains(&self, col: i64, row: i64) -> bool {
        col >= i64::from(self.c0)
            && row >= i64::from(self.r0)
            && col < i64::from(self.c0 + self.cols)
            && row < i64::from(self.r0 + self.rows)
    }
}

/// z = a (x - x0) + b (y - y0) + c: the support plane about the target's xy.
#[derive(Debug, Clone, Copy)]
struct Plane {
    origin: DVec2,
    a: f64,
    b: f64,
    c: f64,
}

impl Plane {
    fn z_at(&self, x: f64, y: f64) -> f64 {
        self.a * (x - self.origin.x) + self.b * (y - self.origin.y) + self.c
    }
}

/// The support plane (module docs, step 2).
fn support_plane(
    window: &Window,
    target: DVec3,
    options: &GraspOptions,
    pixel: (u32, u32),
) -> Result<Plane> {
    let r2 = options.support_radius_m * options.support_radius_m;
    let centre = target.truncate();
    // The support is below the target point (or at it, when the point is on
    // the table), and not further below than the tallest object.
    let (z_lo, z_hi) = (
        target.z - options.max_object_height_m,
        target.z + options.min_object_height_m,
    );
    // Every other pixel in each direction: a quarter of the work, still
    // thousands of table points.
    let near: Vec<DVec3> = window
        .points
        .iter()
        .enumerate()
        .filter(|(k, _)| {
            let (c, r) = (k % window.cols as usize, k / window.cols as usize);
            c % 2 == 0 && r % 2 == 0
        })
        .map(|(_, p)| p)
        .filter(|p| !p.x.is_nan())
        .map(|p| p.as_dvec3())
        .filter(|p| (p.truncate() - centre).length_squared() <= r2 && p.z >= z_lo && p.z <= z_hi)
        .collect();
    if near.len() < options.min_points {
        return Err(GeometryError::NoSupportSurface {
            col: pixel.0,
            row: pixel.1,
            points: near.len(),
            radius_m: options.support_radius_m,
        });
    }
    let (z_min, z_max) = near
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.z), hi.max(p.z))
        });
    let bins = (((z_max - z_min) / SUPPORT_BIN_M).floor() as usize + 1).min(MAX_SUPPORT_BINS);
    let bin = ((z_max - z_min) / bins as f64).max(SUPPORT_BIN_M);
    let mut counts = vec![0u32; bins];
    for p in &near {
        counts[(((p.z - z_min) / bin) as usize).min(bins - 1)] += 1;
    }
    // Three-bin sums, so a level split across two bins counts whole.
    let smoothed: Vec<u32> = (0..bins)
        .map(|i| {
            counts[i.saturating_sub(1)..=(i + 1).min(bins - 1)]
                .iter()
                .sum()
        })
        .collect();
    let fullest = smoothed.iter().copied().max().unwrap_or(0);
    let mut level = smoothed
        .iter()
        .position(|&s| 2 * s >= fullest)
        .expect("the fullest bin qualifies");
    // Climb to that level's own peak.
    while level + 1 < bins && smoothed[level + 1] > smoothed[level] {
        level += 1;
    }
    let level_z = z_min + (level as f64 + 0.5) * bin;

    let band = options.min_object_height_m;
    let mut plane = Plane {
        origin: centre,
        a: 0.0,
        b: 0.0,
        c: level_z,
    };
    for _ in 0..2 {
        let inliers: Vec<DVec3> = near
            .iter()
            .copied()
            .filter(|p| (p.z - plane.z_at(p.x, p.y)).abs() <= band)
            .collect();
        if inliers.len() < options.min_points {
            return Err(GeometryError::NoSupportSurface {
                col: pixel.0,
                row: pixel.1,
                points: inliers.len(),
                radius_m: options.support_radius_m,
            });
        }
        plane = fit_plane(&inliers, centre);
    }
    Ok(plane)
}

/// Least-squares z = a dx + b dy + c about `origin`, or the horizontal
/// plane at the median z when that fit is degenerate or too steep.
fn fit_plane(points: &[DVec3], origin: DVec2) -> Plane {
    let (mut sxx, mut sxy, mut syy, mut sx, mut sy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut sxz, mut syz, mut sz) = (0.0, 0.0, 0.0);
    for p in points {
        let (x, y) = (p.x - origin.x, p.y - origin.y);
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
        sx += x;
        sy += y;
        sxz += x * p.z;
        syz += y * p.z;
        sz += p.z;
    }
    let n = points.len() as f64;
    let m = glam::DMat3::from_cols(
        DVec3::new(sxx, sxy, sx),
        DVec3::new(sxy, syy, sy),
        DVec3::new(sx, sy, n),
    );
    let solution = m.inverse() * DVec3::new(sxz, syz, sz);
    // The xy spread must be at least a centimetre each way for a slope.
    let spread_ok = m.determinant() > 1e-12 * n * n * n && (sxx / n).min(syy / n) > 1e-4;
    let tilt = DVec2::new(solution.x, solution.y).length().atan();
    if solution.is_finite() && spread_ok && tilt <= MAX_SUPPORT_TILT_RAD {
        Plane {
            origin,
            a: solution.x,
            b: solution.y,
            c: solution.z,
        }
    } else {
        let mut z: Vec<f64> = points.iter().map(|p| p.z).collect();
        Plane {
            origin,
            a: 0.0,
            b: 0.0,
            c: quantile(&mut z, 0.5),
        }
    }
}

/// The target pixel if it stands above the support, else the nearest such
/// pixel within `seed_search_px` (module docs, step 3).
fn find_seed(
    window: &Window,
    heights: &[f32],
    (col, row): (u32, u32),
    options: &GraspOptions,
    plane: &Plane,
) -> Result<(u32, u32)> {
    let min_h = options.min_object_height_m as f32;
    let search = i64::from(options.seed_search_px);
    let mut best: Option<(i64, (u32, u32))> = None;
    let mut highest = f32::NEG_INFINITY;
    for dr in -search..=search {
        for dc in -search..=search {
            let (c, r) = (i64::from(col) + dc, i64::from(row) + dr);
            if !window.contains(c, r) {
                continue;
            }
            let (c, r) = (c as u32, r as u32);
            let h = heights[window.index(c, r)];
            if h.is_nan() {
                continue;
            }
            highest = highest.max(h);
            let d2 = dc * dc + dr * dr;
            if h > min_h && best.is_none_or(|(b, _)| d2 < b) {
                best = Some((d2, (c, r)));
            }
        }
    }
    match best {
        Some((_, seed)) => Ok(seed),
        None => {
            let at = heights[window.index(col, row)];
            let point = window.points[window.index(col, row)];
            Err(GeometryError::NoObjectAtGraspPoint {
                col,
                row,
                support_z_m: if point.x.is_nan() {
                    plane.c
                } else {
                    plane.z_at(point.x.into(), point.y.into())
                },
                height_at_pixel_m: f64::from(at),
                highest_nearby_m: f64::from(highest),
                search_px: options.seed_search_px,
                min_object_height_m: options.min_object_height_m,
            })
        }
    }
}

/// 8-connected flood fill from `seed` over pixels above the support, within
/// the support radius, across depth steps of at most `max_depth_step_m`; and
/// whether it was cut (`Segmented::segment_cut`) in an image of size `image`.
fn flood_fill(
    window: &Window,
    heights: &[f32],
    seed: (u32, u32),
    centre: DVec2,
    image: (u32, u32),
    options: &GraspOptions,
) -> (Vec<usize>, bool) {
    let min_h = options.min_object_height_m as f32;
    let step = options.max_depth_step_m as f32;
    let r2 = options.support_radius_m * options.support_radius_m;
    let mut visited = vec![false; window.points.len()];
    let start = window.index(seed.0, seed.1);
    visited[start] = true;
    let mut segment = vec![start];
    let mut cut = false;
    let mut next = 0;
    let (cols, rows) = (i64::from(window.cols), i64::from(window.rows));
    while next < segment.len() {
        let k = segment[next];
        next += 1;
        let (c, r) = ((k as i64) % cols, (k as i64) / cols);
        let d = window.depths[k];
        for (dc, dr) in [
            (-1, -1),
            (0, -1),
            (1, -1),
            (-1, 0),
            (1, 0),
            (-1, 1),
            (0, 1),
            (1, 1),
        ] {
            let (nc, nr) = (c + dc, r + dr);
            if nc < 0 || nr < 0 || nc >= cols || nr >= rows {
                // What lies past the window's edge is not known; past the
                // image's edge nothing is seen, so the footprint is what
                // the camera shows of it.
                let image_edge = (nc < 0 && window.c0 == 0)
                    || (nr < 0 && window.r0 == 0)
                    || (nc >= cols && window.c0 + window.cols == image.0)
                    || (nr >= rows && window.r0 + window.rows == image.1);
                cut |= !image_edge;
                continue;
            }
            let n = (nr * cols + nc) as usize;
            // NaN heights and depths fail every comparison.
            let joins = heights[n] > min_h && (window.depths[n] - d).abs() <= step;
            if visited[n] || !joins {
                continue;
            }
            let p = window.points[n];
            if (DVec2::new(p.x.into(), p.y.into()) - centre).length_squared() > r2 {
                cut = true;
                continue;
            }
            visited[n] = true;
            segment.push(n);
        }
    }
    (segment, cut)
}

/// The major axis (unit xy) of the weighted covariance of the local part's
/// *footprint* and the minor over major eigenvalue ratio.
///
/// The points are binned into square xy cells of `cell_m` and each occupied
/// cell counts once, at the mean of its points, with the mean of their
/// weights. Counting pixels instead would let the object's vertical sides
/// (many pixels over a line of footprint, and only on the sides facing the
/// camera) pull the axis towards themselves; a tall narrow box would then
/// look like an L.
fn principal_axis(
    window: &Window,
    local: &[usize],
    weights: &[f64],
    origin: DVec2,
    radius_m: f64,
    cell_m: f64,
) -> (DVec2, f64) {
    // Enough cells to cover the local disc, at most 256 x 256.
    let cell = cell_m.max(2.0 * radius_m / 255.0);
    let side = (2.0 * radius_m / cell).ceil() as usize + 1;
    // Per cell: weight sum, xy sum, count.
    let mut cells = vec![(0.0f64, DVec2::ZERO, 0u32); side * side];
    for (&k, &w) in local.iter().zip(weights) {
        if w <= 0.0 {
            continue;
        }
        let p = window.points[k];
        let d = DVec2::new(p.x.into(), p.y.into()) - origin;
        let i = (((d.x + radius_m) / cell) as usize).min(side - 1);
        let j = (((d.y + radius_m) / cell) as usize).min(side - 1);
        let c = &mut cells[j * side + i];
        c.0 += w;
        c.1 += d;
        c.2 += 1;
    }
    let occupied: Vec<(f64, DVec2)> = cells
        .iter()
        .filter(|c| c.2 > 0)
        .map(|c| (c.0 / f64::from(c.2), c.1 / f64::from(c.2)))
        .collect();
    let total: f64 = occupied.iter().map(|c| c.0).sum();
    let mean = occupied.iter().map(|&(w, d)| d * w).sum::<DVec2>() / total;
    let (mut cxx, mut cxy, mut cyy) = (0.0, 0.0, 0.0);
    for &(w, d) in &occupied {
        let d = d - mean;
        cxx += w * d.x * d.x;
        cxy += w * d.x * d.y;
        cyy += w * d.y * d.y;
    }
    let (cxx, cxy, cyy) = (cxx / total, cxy / total, cyy / total);
    // Eigen decomposition of [[cxx, cxy], [cxy, cyy]] in closed form.
    let half_trace = (cxx + cyy) / 2.0;
    let radius = (((cxx - cyy) / 2.0).powi(2) + cxy * cxy).sqrt();
    let (major_value, minor_value) = (half_trace + radius, half_trace - radius);
    let angle = 0.5 * f64::atan2(2.0 * cxy, cxx - cyy);
    let ratio = if major_value > 0.0 {
        (minor_value / major_value).clamp(0.0, 1.0)
    } else {
        1.0
    };
    (DVec2::new(angle.cos(), angle.sin()), ratio)
}

/// The `q` quantile (0..=1) by nearest rank; reorders `values`, which must
/// be non-empty and free of NaN.
pub(crate) fn quantile(values: &mut [f64], q: f64) -> f64 {
    let k = ((values.len() - 1) as f64 * q).round() as usize;
    *values.select_nth_unstable_by(k, f64::total_cmp).1
}
