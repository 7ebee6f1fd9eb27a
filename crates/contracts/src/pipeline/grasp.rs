//! `[grasp]`: the gripper's numbers for the grasp from perception
//! (`pvla_geometry::GraspOptions`), and what the release puts over the
//! PLACE point.
//!
//! [`GRASP_NUMBERS`] is the one list of the numeric keys: this reader takes
//! exactly those, `pvla check` prints each with its value, and
//! `docs/pipeline.md` documents each (`tests/pipeline_docs.rs` holds the
//! page to the list, the defaults included).

use pvla_geometry::GraspOptions;

use crate::document::Node;
use crate::error::{ContractsError, PipelineDiagnostic};
use crate::reader::{Result, TableReader};

pub(super) const TABLE: &str = "[grasp]";
/// The key that is not a number.
pub const RELEASE_OVER: &str = "release_over";

/// What a pick-and-place release puts over the PLACE point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ReleaseOver {
    /// The pinch (the paper's PLACE: the tool goes to the point). Right for
    /// an object held at its middle (a block, a can).
    #[default]
    Pinch,
    /// The held object's footprint centre as perception measured it at the
    /// grasp (`pvla_geometry::GraspPose::footprint_centre`, sent to the
    /// executor as the grasp's `object_centre`): a bowl held by its rim
    /// lands centred on the plate, not a radius off.
    ObjectCentre,
}

impl ReleaseOver {
    pub fn as_str(self) -> &'static str {
        match self {
            ReleaseOver::Pinch => "pinch",
            ReleaseOver::ObjectCentre => "object_centre",
        }
    }
}

/// One numeric `[grasp]` key: the [`GraspOptions`] field of its name.
#[derive(Debug, Clone, Copy)]
pub struct GraspNumber {
    /// The key, also the field's name.
    pub key: &'static str,
    /// What it sets, in a line (`pvla check` prints it beside the value).
    pub meaning: &'static str,
    get: fn(&GraspOptions) -> f64,
    set: fn(&mut GraspOptions, f64),
}

impl GraspNumber {
    /// Its value in `options`.
    pub fn value(&self, options: &GraspOptions) -> f64 {
        (self.get)(options)
    }
}

/// A [`GraspNumber`] for the field `$field`, keyed by the field's name.
macro_rules! grasp_number {
    ($field:ident, $meaning:expr) => {
        GraspNumber {
            key: stringify!($field),
            meaning: $meaning,
            get: |o| o.$field,
            set: |o, v| o.$field = v,
        }
    };
}

/// The numeric `[grasp]` keys: what differs between grippers (and scenes).
pub const GRASP_NUMBERS: &[GraspNumber] = &[
    grasp_number!(max_opening_m, "widest jaw opening, metres"),
    grasp_number!(
        opening_margin_m,
        "added to the measured width for the opening, metres"
    ),
    grasp_number!(
        compact_extent_m,
        "a footprint at most this wide every way is compact: pinched at the middle of its top"
    ),
    grasp_number!(
        pad_reach_m,
        "how far below the pinch the pads reach: the width is measured on what they close on"
    ),
    grasp_number!(
        max_grasp_depth_m,
        "the pinch is at most this far below the object's top"
    ),
    grasp_number!(
        grasp_height_fraction,
        "the pinch's height above the support, as a fraction of the object's, in (0, 1]"
    ),
    grasp_number!(
        local_radius_m,
        "radius around the contact whose axis and width are measured"
    ),
    grasp_number!(
        max_object_height_m,
        "the tallest object: the support is looked for at most this far below the point"
    ),
    grasp_number!(
        support_radius_m,
        "radius around the point in which the depth is read and the support estimated"
    ),
    grasp_number!(
        hand_half_length_m,
        "half the hand's length along the closing axis (0: no clearance checked)"
    ),
    grasp_number!(
        hand_half_width_m,
        "half the hand's width across the closing axis"
    ),
    grasp_number!(
        hand_height_m,
        "height of the hand's underside above the pinch (the fingers' length)"
    ),
];

/// Every key `[grasp]` takes.
pub(super) fn keys() -> Vec<&'static str> {
    GRASP_NUMBERS
        .iter()
        .map(|n| n.key)
        .chain([RELEASE_OVER])
        .collect()
}

/// `[grasp]` over [`GraspOptions::default`], validated (a bad value is
/// reported at its key), and its `release_over`.
pub(super) fn read(node: &Node) -> Result<(GraspOptions, ReleaseOver)> {
    let t = TableReader::new(node, TABLE, &keys())?;
    let release_over = match t.opt_string(RELEASE_OVER)? {
        None => ReleaseOver::default(),
        Some(v) => match v.value.as_str() {
            "pinch" => ReleaseOver::Pinch,
            "object_centre" => ReleaseOver::ObjectCentre,
            other => {
                return Err(PipelineDiagnostic::new(
                    v.at.clone(),
                    format!("unknown release_over `{other}` in [grasp]"),
                )
                .with_help(
                    "the release puts the `pinch` or the `object_centre` over the PLACE point",
                )
                .into());
            }
        },
    };
    let mut options = GraspOptions::default();
    for number in GRASP_NUMBERS {
        let Some(value) = t.opt_float(number.key)? else {
            continue;
        };
        (number.set)(&mut options, value.value);
        if let Err(e) = options.validate() {
            return Err(ContractsError::at(&value.at, format!("[grasp] {e}")));
        }
    }
    Ok((options, release_over))
}
