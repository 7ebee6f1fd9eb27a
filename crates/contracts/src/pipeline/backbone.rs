//! `[backbone]`: which registered backbone reads the image and the query,
//! and the checkpoint it loads.

use std::path::PathBuf;

use crate::document::Node;
use crate::reader::{Result, TableReader};
use crate::source::Located;

pub(super) const TABLE: &str = "[backbone]";
pub(super) const KEYS: &[&str] = &["kind", "checkpoint", "heads"];

/// `[backbone]`, the vision-language backbone: a registered kind and the checkpoint
/// directory it loads from.
///
/// The kinds are not known here: backbones register themselves with
/// `pvla-grounding`'s registry (`pvla_grounding::readout`), and the runner
/// and `pvla check` resolve `kind` there, reporting an unknown one at this
/// key.
#[derive(Debug, Clone, PartialEq)]
pub struct BackboneSection {
    /// The registered backbone kind (`embedded`, `qwen2_5_vl`, ...).
    pub kind: Located<String>,
    /// The checkpoint directory, relative to the file that names it.
    pub checkpoint: Located<PathBuf>,
    /// Typed heads trained on this backbone while it stayed frozen (the
    /// directory `pvla train` writes with `heads.json`), for kinds whose
    /// checkpoint holds none.
    pub heads: Option<Located<PathBuf>>,
}

impl BackboneSection {
    pub fn kind(&self) -> &str {
        &self.kind.value
    }
}

pub(super) fn read(node: &Node) -> Result<BackboneSection> {
    let t = TableReader::new(node, TABLE, KEYS)?;
    Ok(BackboneSection {
        kind: t.string("kind")?,
        checkpoint: t.path("checkpoint")?,
        heads: t.opt_path("heads")?,
    })
}
