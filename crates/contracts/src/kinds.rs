//! Geometry kinds: what a head emits and what a slot consumes.

use serde::{Deserialize, Serialize};

pub use pvla_interface::GeometryKind;

/// A geometry kind with its size: what one head emits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TargetGeometry {
    Point,
    /// A `height x width` heatmap of logits.
    Heatmap {
        height: u32,
        width: u32,
    },
    /// `waypoints` normalized image points, in order.
    Trajectory {
        waypoints: u32,
    },
}

impl TargetGeometry {
    pub fn kind(self) -> GeometryKind {
        match self {
            TargetGeometry::Point => GeometryKind::Point,
            TargetGeometry::Heatmap { .. } => GeometryKind::Heatmap,
            TargetGeometry::Trajectory { .. } => GeometryKind::Trajectory,
        }
    }
}

impl std::fmt::Display for TargetGeometry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TargetGeometry::Point => f.write_str("point"),
            TargetGeometry::Heatmap { height, width } => write!(f, "heatmap ({height} x {width})"),
            TargetGeometry::Trajectory { waypoints } => {
                write!(f, "trajectory ({waypoints} waypoints)")
            }
        }
    }
}

/// How a slot reads its head's output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Readout {
    /// The head emits exactly the kind the slot consumes.
    Direct,
    /// A point slot bound to a heatmap head takes the heatmap's peak
    /// (i*, j*) -> (j*/(W_o-1), i*/(H_o-1)) as its contact point.
    HeatmapPeak,
}

/// How a slot consuming `consumed` reads a head that emits `emitted`, or
/// `None` when it cannot: a point slot accepts a point, or a heatmap through
/// its peak; a trajectory slot needs a trajectory; a heatmap slot needs a
/// heatmap. Nothing collapses a trajectory into a point: which waypoint
/// would be the target is a decision the contract must make explicitly.
pub fn readout(consumed: GeometryKind, emitted: GeometryKind) -> Option<Readout> {
    match (consumed, emitted) {
        (a, b) if a == b => Some(Readout::Direct),
        (GeometryKind::Point, GeometryKind::Heatmap) => Some(Readout::HeatmapPeak),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use GeometryKind::*;

    #[test]
    fn point_slots_take_points_and_heatmap_peaks() {
        assert_eq!(readout(Point, Point), Some(Readout::Direct));
        assert_eq!(readout(Point, Heatmap), Some(Readout::HeatmapPeak));
        assert_eq!(readout(Point, Trajectory), None);
    }

    #[test]
    fn trajectory_slots_need_trajectories() {
        assert_eq!(readout(Trajectory, Trajectory), Some(Readout::Direct));
        assert_eq!(readout(Trajectory, Point), None);
        assert_eq!(readout(Trajectory, Heatmap), None);
    }

    #[test]
    fn heatmap_slots_need_heatmaps() {
        assert_eq!(readout(Heatmap, Heatmap), Some(Readout::Direct));
        assert_eq!(readout(Heatmap, Point), None);
    }

    #[test]
    fn target_geometry_reports_its_kind() {
        assert_eq!(
            TargetGeometry::Heatmap {
                height: 64,
                width: 64
            }
            .kind(),
            Heatmap
        );
        assert_eq!(
            TargetGeometry::Trajectory { waypoints: 8 }.kind(),
            Trajectory
        );
        assert_eq!(TargetGeometry::Point.to_string(), "point");
    }
}
