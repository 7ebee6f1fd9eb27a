//! The geometry kind of a spatial target.

use serde::{Deserialize, Serialize};

/// The geometric type of a spatial target, independent of the head that made it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GeometryKind {
    /// One normalized image point (x, y) in \[0,1\]^2.
    Point,
    /// A dense heatmap of logits (h x w); its peak is a contact point.
    Heatmap,
    /// An ordered sequence of normalized image waypoints (T = 8 in the paper).
    Trajectory,
}

impl GeometryKind {
    /// The name used in pipeline files and wire formats.
    pub fn as_str(self) -> &'static str {
        match self {
            GeometryKind::Point => "point",
            GeometryKind::Heatmap => "heatmap",
            GeometryKind::Trajectory => "trajectory",
        }
    }
}

impl std::fmt::Display for GeometryKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}
