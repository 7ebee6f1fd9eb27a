//! The object in the gripper, measured again once it is lifted.
//!
//! The footprint centre a grasp measures on the table (grasp step 10) is
//! the middle of the depth segment under the pinch, and a segment cannot
//! tell an object from another one it touches: a bowl leaning on a ramekin
//! is measured with the ramekin, its centre a few centimetres off. Lifted,
//! the object hangs free, and what is in the air around the jaws is the
//! object. [`held_object_centre`] measures it there, from two depth images
//! of the same camera: the first observation of the episode (the object on
//! the table) and one taken with the object held up.
//!
//! A pixel is the held object's when all of these hold:
//! - its point lies within [`HeldRegion::radius_m`] (xy) of the tool, and
//!   between [`HeldRegion::floor_z`] (above what stood on the support
//!   before the lift: nothing of the scene that the object did not carry up
//!   reaches so high near the jaws, see below) and
//!   [`HELD_ABOVE_TOOL_M`] above the tool (higher is the hand and the arm);
//! - it is not where the fingers are: a box around the tool, along the
//!   closing axis to [`FINGER_CLEARANCE_M`] beyond half the jaw opening,
//!   [`FINGER_HALF_WIDTH_M`] across it, from [`FINGER_BELOW_TOOL_M`] under
//!   the tool up (the rim the jaws hold, seen beside the fingers, stays);
//! - it came nearer the camera since the first image, by at least
//!   [`HeldOptions::moved_m`]: the object lifted in front of what was
//!   behind it. A tall neighbour that stood there before (a cabinet, a
//!   bottle) has not moved and is not counted.
//!
//! The centre is the middle of those points' robust x and y extents (the
//! [`HeldOptions::width_percentile`] quantiles), as grasp step 10 measures
//! a footprint: the sides the camera sees and the top lie over the
//! footprint, so the hidden far sides do not move it. Fewer than
//! [`HeldOptions::min_points`] such points (the object dropped, the view
//! blocked by the arm) is `None`: the caller keeps what it had.

use glam::{DVec2, DVec3};

use crate::camera::PosedCamera;
use crate::depth::{DepthRange, DepthView};
use crate::error::Result;
use crate::grasp::quantile;
use crate::lift::check_sizes;
use crate::pixel::PixelPoint;

/// Points more than this above the tool are the hand and the arm, metres.
pub const HELD_ABOVE_TOOL_M: f64 = 0.02;

/// The fingers' box (module docs), metres: along the closing axis this far
/// beyond half the opening, this far either side across it, from this far
/// under the tool up (a Panda finger is about 2 cm wide and 1 cm thick, its
/// pad reaching 1 cm under the point between the pads).
pub const FINGER_CLEARANCE_M: f64 = 0.015;
pub const FINGER_HALF_WIDTH_M: f64 = 0.012;
pub const FINGER_BELOW_TOOL_M: f64 = 0.02;

/// Where the held object can be, in the robot frame, at the second image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeldRegion {
    /// The tool's position (the point between the finger pads).
    pub tool: DVec3,
    /// The horizontal axis the jaws close along (unit).
    pub closing_axis: DVec2,
    /// The jaws' opening at the grasp, metres.
    pub opening_m: f64,
    /// How far from the tool (xy) the object may reach, metres.
    pub radius_m: f64,
    /// Points lower than this are not the held object: the support the
    /// object was lifted from, and what stands on it.
    pub floor_z: f64,
}

/// How a held object is told from the rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeldOptions {
    /// A pixel is the held object's only if it came at least this much
    /// nearer the camera since the first image, metres.
    pub moved_m: f64,
    /// The robust extent's quantile (as [`crate::GraspOptions::width_percentile`]).
    pub width_percentile: f64,
    /// Fewer points than this: the object is not seen.
    pub min_points: usize,
    /// Depth readings outside this range are no reading.
    pub depth_range: DepthRange,
}

impl Default for HeldOptions {
    /// 1 cm moved, the 1 % quantiles, 10 points, readings from 5 cm to 10 m.
    fn default() -> HeldOptions {
        HeldOptions {
            moved_m: 0.01,
            width_percentile: 0.01,
            min_points: 10,
            depth_range: DepthRange::new(0.05, 10.0).expect("a constant valid range"),
        }
    }
}

/// What [`held_object_centre`] saw of the held object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeldObject {
    /// The middle of its footprint (x, y), robot frame, metres.
    pub centre: DVec2,
    /// Pixels counted as the object.
    pub points: usize,
}

/// The footprint centre of the object held in `region`, from depth image
/// `before` (the episode's first) and `now` (the object lifted), both of
/// `camera`; `None` when fewer than [`HeldOptions::min_points`] pixels are
/// the object's (module docs). Images of another size than the camera's, or
/// of different sizes, are an error.
pub fn held_object_centre(
    before: &DepthView<'_>,
    now: &DepthView<'_>,
    camera: &PosedCamera,
    region: &HeldRegion,
    options: &HeldOptions,
) -> Result<Option<HeldObject>> {
    check_sizes(before, &camera.intrinsics)?;
    check_sizes(now, &camera.intrinsics)?;
    let valid = |d: f64| options.depth_range.check(d).is_ok();
    let tool_xy = region.tool.truncate();
    let fingers_along = region.opening_m / 2.0 + FINGER_CLEARANCE_M;
    let across_axis = region.closing_axis.perp();
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for row in 0..now.height() {
        for col in 0..now.width() {
            let d = now.raw_metres(col, row)?;
            if !valid(d) {
                continue;
            }
            // Nearer than before; no reading before means nothing was there
            // within range, so whatever is there now arrived.
            let was = before.raw_metres(col, row)?;
            if valid(was) && was - d < options.moved_m {
                continue;
            }
            let p = camera.back_project(PixelPoint::new(f64::from(col), f64::from(row))?, d)?;
            let d_xy = p.truncate() - tool_xy;
            let in_reach = d_xy.length() <= region.radius_m
                && p.z >= region.floor_z
                && p.z <= region.tool.z + HELD_ABOVE_TOOL_M;
            let on_fingers = d_xy.dot(region.closing_axis).abs() <= fingers_along
                && d_xy.dot(across_axis).abs() <= FINGER_HALF_WIDTH_M
                && p.z >= region.tool.z - FINGER_BELOW_TOOL_M;
            if in_reach && !on_fingers {
                xs.push(p.x);
                ys.push(p.y);
            }
        }
    }
    if xs.len() < options.min_points {
        return Ok(None);
    }
    let points = xs.len();
    let middle = |v: &mut Vec<f64>| {
        let lo = quantile(v, options.width_percentile);
        let hi = quantile(v, 1.0 - options.width_percentile);
        (lo + hi) / 2.0
    };
    Ok(Some(HeldObject {
        centre: DVec2::new(middle(&mut xs), middle(&mut ys)),
        points,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GeometryError;
    use crate::{PinholeCamera, RigidTransform};

    /// A camera 1 m above the robot's origin looking straight down (camera
    /// x = robot x, camera y = -robot y, camera z = -robot z), 200x200
    /// pixels of 5 mm at the table (z = 0).
    fn camera() -> PosedCamera {
        let intrinsics = PinholeCamera::new(200, 200, 200.0, 200.0, 99.5, 99.5).unwrap();
        let robot_from_camera =
            RigidTransform::from_quat_xyzw(DVec3::new(0.0, 0.0, 1.0), [1.0, 0.0, 0.0, 0.0])
                .unwrap();
        PosedCamera {
            intrinsics,
            robot_from_camera,
        }
    }

    /// Depth of a scene of discs (centre, radius, top height) over a table
    /// at z = 0, seen from [`camera`].
    fn render(discs: &[(DVec2, f64, f64)]) -> Vec<f32> {
        let cam = camera();
        let mut depth = vec![0.0f32; 200 * 200];
        for row in 0..200u32 {
            for col in 0..200u32 {
                let pixel = PixelPoint::new(col.into(), row.into()).unwrap();
                // The highest disc top the pixel's ray meets.
                let top = discs
                    .iter()
                    .filter(|&&(c, r, h)| {
                        let p = cam.back_project(pixel, 1.0 - h).unwrap();
                        c.distance(p.truncate()) <= r
                    })
                    .map(|&(_, _, h)| h)
                    .fold(0.0f64, f64::max);
                depth[(row * 200 + col) as usize] = (1.0 - top) as f32;
            }
        }
        depth
    }

    fn centre_of(
        before: &[(DVec2, f64, f64)],
        now: &[(DVec2, f64, f64)],
        region: &HeldRegion,
    ) -> Option<HeldObject> {
        let (b, n) = (render(before), render(now));
        held_object_centre(
            &DepthView::metres(200, 200, &b).unwrap(),
            &DepthView::metres(200, 200, &n).unwrap(),
            &camera(),
            region,
            &HeldOptions::default(),
        )
        .unwrap()
    }

    #[test]
    fn a_lifted_bowl_is_measured_without_the_ramekin_it_touched() {
        // A bowl of 6 cm radius held by its rim, touching a ramekin on the
        // table; lifted 12 cm. On the table, one segment would hold both.
        let bowl = DVec2::new(0.10, 0.00);
        let ramekin = (DVec2::new(0.19, 0.00), 0.035, 0.04);
        let tool = DVec3::new(0.045, 0.0, 0.16);
        let before = [(bowl, 0.06, 0.05), ramekin];
        let now = [(bowl, 0.06, 0.17), ramekin];
        let region = HeldRegion {
            tool,
            closing_axis: DVec2::X,
            opening_m: 0.02,
            radius_m: 0.14,
            floor_z: 0.08,
        };
        let held = centre_of(&before, &now, &region).expect("the bowl is seen");
        assert!(
            held.centre.distance(bowl) < 0.01,
            "centre {} (bowl at {bowl})",
            held.centre
        );
    }

    #[test]
    fn a_tall_neighbour_that_did_not_move_is_not_the_object() {
        // A box 20 cm tall beside the jaws, there before and after: only the
        // lifted block counts.
        let block = DVec2::new(0.0, 0.0);
        let tower = (DVec2::new(0.0, 0.09), 0.03, 0.20);
        let before = [(block, 0.03, 0.04), tower];
        let now = [(block, 0.03, 0.14), tower];
        let region = HeldRegion {
            tool: DVec3::new(0.0, 0.0, 0.13),
            closing_axis: DVec2::X,
            opening_m: 0.0,
            radius_m: 0.14,
            floor_z: 0.06,
        };
        let held = centre_of(&before, &now, &region).expect("the block is seen");
        assert!(held.centre.distance(block) < 0.01, "centre {}", held.centre);
    }

    #[test]
    fn nothing_lifted_is_none_and_a_wrong_size_is_an_error() {
        let scene = [(DVec2::new(0.0, 0.0), 0.03, 0.04)];
        let region = HeldRegion {
            tool: DVec3::new(0.0, 0.0, 0.13),
            closing_axis: DVec2::X,
            opening_m: 0.02,
            radius_m: 0.14,
            floor_z: 0.06,
        };
        assert_eq!(centre_of(&scene, &scene, &region), None);
        let small = vec![1.0f32; 100 * 100];
        let full = render(&scene);
        let err = held_object_centre(
            &DepthView::metres(100, 100, &small).unwrap(),
            &DepthView::metres(200, 200, &full).unwrap(),
            &camera(),
            &region,
            &HeldOptions::default(),
        )
        .unwrap_err();
        assert!(
            matches!(err, GeometryError::DepthCameraSizeMismatch { .. }),
            "{err}"
        );
    }
}
