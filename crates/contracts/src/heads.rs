//! Head kinds and what each one emits.
//!
//! | kind | reads | emits |
//! |---|---|---|
//! | `pointing` | learned pointer queries over the grounded states | a point |
//! | `ofg` | FiLM-modulated visual features through a heatmap decoder | a heatmap; a point slot takes its peak |
//! | `vtg` | learned waypoint queries with temporal encodings | a trajectory of `waypoints` points |
//! | `attention` | the backbone's attention from the query onto the image tokens, no learned decoder | a point (the attention peak) |
//! | `text` | the backbone's generated text, Embodied-R1's `<point>[[x, y], ...]</point>` | its configured `output` |
//!
//! A `text` head emits whatever its prompt asks the model to write, so its
//! geometry cannot be inferred: `output = "point"` parses one coordinate
//! pair, `output = "trajectory"` parses `waypoints` pairs. It is required,
//! because guessing it would move a type error from load time to mid-episode.
//! A text head never emits a heatmap: text carries no dense evidence.

use crate::kinds::TargetGeometry;
use crate::source::Location;

/// The name of a head kind in pipeline files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum HeadKind {
    Pointing,
    Ofg,
    Vtg,
    Attention,
    Text,
}

impl HeadKind {
    pub const ALL: [HeadKind; 5] = [
        HeadKind::Pointing,
        HeadKind::Ofg,
        HeadKind::Vtg,
        HeadKind::Attention,
        HeadKind::Text,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            HeadKind::Pointing => "pointing",
            HeadKind::Ofg => "ofg",
            HeadKind::Vtg => "vtg",
            HeadKind::Attention => "attention",
            HeadKind::Text => "text",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        HeadKind::ALL.into_iter().find(|k| k.as_str() == name)
    }
}

impl std::fmt::Display for HeadKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Waypoints per trajectory in the paper (T = 8).
pub const DEFAULT_WAYPOINTS: u32 = 8;
/// Learned queries per head: the paper's sweep peaks at eight.
pub const DEFAULT_QUERIES: u32 = 8;
/// Tokens a text head may generate before its answer is cut off.
pub const DEFAULT_MAX_NEW_TOKENS: u32 = 256;

/// What a `text` head is asked to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TextOutput {
    Point,
    Trajectory { waypoints: u32 },
}

/// A head's kind with the settings of that kind.
#[derive(Debug, Clone, PartialEq)]
pub enum HeadSpec {
    Pointing {
        queries: u32,
        lora: Option<String>,
    },
    Ofg {
        queries: u32,
        lora: Option<String>,
        /// Output heatmap size (H_o, W_o).
        heatmap_height: u32,
        heatmap_width: u32,
    },
    Vtg {
        waypoints: u32,
        lora: Option<String>,
    },
    Attention {
        lora: Option<String>,
    },
    Text {
        output: TextOutput,
        max_new_tokens: u32,
        lora: Option<String>,
    },
}

impl HeadSpec {
    pub fn kind(&self) -> HeadKind {
        match self {
            HeadSpec::Pointing { .. } => HeadKind::Pointing,
            HeadSpec::Ofg { .. } => HeadKind::Ofg,
            HeadSpec::Vtg { .. } => HeadKind::Vtg,
            HeadSpec::Attention { .. } => HeadKind::Attention,
            HeadSpec::Text { .. } => HeadKind::Text,
        }
    }

    /// The geometry this head emits.
    pub fn emits(&self) -> TargetGeometry {
        match *self {
            HeadSpec::Pointing { .. } | HeadSpec::Attention { .. } => TargetGeometry::Point,
            HeadSpec::Ofg {
                heatmap_height,
                heatmap_width,
                ..
            } => TargetGeometry::Heatmap {
                height: heatmap_height,
                width: heatmap_width,
            },
            HeadSpec::Vtg { waypoints, .. } => TargetGeometry::Trajectory { waypoints },
            HeadSpec::Text { output, .. } => match output {
                TextOutput::Point => TargetGeometry::Point,
                TextOutput::Trajectory { waypoints } => TargetGeometry::Trajectory { waypoints },
            },
        }
    }

    /// The LoRA adapter the head runs the backbone with, if any.
    pub fn lora(&self) -> Option<&str> {
        match self {
            HeadSpec::Pointing { lora, .. }
            | HeadSpec::Ofg { lora, .. }
            | HeadSpec::Vtg { lora, .. }
            | HeadSpec::Attention { lora }
            | HeadSpec::Text { lora, .. } => lora.as_deref(),
        }
    }
}

/// A `[heads.<name>]` entry.
#[derive(Debug, Clone, PartialEq)]
pub struct Head {
    pub name: String,
    pub spec: HeadSpec,
    /// The `[heads.<name>]` key.
    pub at: Location,
    /// The `kind` value.
    pub kind_at: Location,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinds::GeometryKind;

    #[test]
    fn each_head_kind_emits_its_geometry() {
        let pointing = HeadSpec::Pointing {
            queries: 8,
            lora: None,
        };
        assert_eq!(pointing.emits().kind(), GeometryKind::Point);
        let ofg = HeadSpec::Ofg {
            queries: 8,
            lora: Some("ofg".into()),
            heatmap_height: 32,
            heatmap_width: 48,
        };
        assert_eq!(
            ofg.emits(),
            TargetGeometry::Heatmap {
                height: 32,
                width: 48
            }
        );
        let vtg = HeadSpec::Vtg {
            waypoints: 8,
            lora: None,
        };
        assert_eq!(vtg.emits(), TargetGeometry::Trajectory { waypoints: 8 });
        assert_eq!(
            HeadSpec::Attention { lora: None }.emits(),
            TargetGeometry::Point
        );
    }

    #[test]
    fn text_heads_emit_their_configured_output() {
        let point = HeadSpec::Text {
            output: TextOutput::Point,
            max_new_tokens: 64,
            lora: None,
        };
        assert_eq!(point.emits(), TargetGeometry::Point);
        let trace = HeadSpec::Text {
            output: TextOutput::Trajectory { waypoints: 8 },
            max_new_tokens: 256,
            lora: None,
        };
        assert_eq!(trace.emits().kind(), GeometryKind::Trajectory);
    }

    #[test]
    fn kind_names_round_trip() {
        for kind in HeadKind::ALL {
            assert_eq!(HeadKind::from_name(kind.as_str()), Some(kind));
        }
        assert_eq!(HeadKind::from_name("pointer"), None);
    }
}
