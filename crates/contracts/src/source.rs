//! Where a value of a pipeline came from: the file, its text, and the byte
//! span inside it.
//!
//! Every value the loader reads carries a [`Location`], so an error found at
//! any stage (the schema, a template, a later registry look-up in the CLI)
//! can name `file:line:column` and show the offending line. A location holds
//! its file's text behind an `Arc`, so it stays renderable after the loader
//! is gone and across the files of an `extends` chain.

use std::fmt;
use std::ops::Range;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

use miette::NamedSource;

/// One pipeline file as read from disk.
#[derive(Debug)]
pub struct SourceFile {
    path: PathBuf,
    named: NamedSource<String>,
    /// 0 for the file that was loaded, 1 for the base it extends, and so on.
    extends_depth: usize,
}

impl SourceFile {
    /// `path` is the path as the user (or the `extends` that led here) wrote
    /// it; it is what diagnostics print.
    pub fn new(path: PathBuf, text: String) -> Arc<Self> {
        Self::in_chain(path, text, 0)
    }

    /// A file `extends_depth` links up an `extends` chain.
    pub(crate) fn in_chain(path: PathBuf, text: String, extends_depth: usize) -> Arc<Self> {
        let named = NamedSource::new(path.display().to_string(), text);
        Arc::new(SourceFile {
            path,
            named,
            extends_depth,
        })
    }

    /// How far up the `extends` chain this file is (0: the loaded file).
    pub fn extends_depth(&self) -> usize {
        self.extends_depth
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn text(&self) -> &str {
        self.named.inner()
    }

    pub(crate) fn named(&self) -> &NamedSource<String> {
        &self.named
    }

    /// 1-based line and column (in characters) of a byte offset.
    pub fn line_column(&self, offset: usize) -> (usize, usize) {
        let text = self.text();
        let offset = floor_char_boundary(text, offset.min(text.len()));
        let before = &text[..offset];
        let line = before.matches('\n').count() + 1;
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        let column = text[line_start..offset].chars().count() + 1;
        (line, column)
    }
}

fn floor_char_boundary(text: &str, mut offset: usize) -> usize {
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    offset
}

/// A byte span in one pipeline file.
#[derive(Clone)]
pub struct Location {
    file: Arc<SourceFile>,
    span: Range<usize>,
}

impl Location {
    pub fn new(file: Arc<SourceFile>, span: Range<usize>) -> Self {
        Location { file, span }
    }

    pub fn file(&self) -> &Arc<SourceFile> {
        &self.file
    }

    pub fn path(&self) -> &Path {
        self.file.path()
    }

    pub fn span(&self) -> Range<usize> {
        self.span.clone()
    }

    /// The text the span covers, as written in the file (quotes included).
    pub fn raw(&self) -> &str {
        self.file.text().get(self.span.clone()).unwrap_or("")
    }

    /// 1-based (line, column) of the start of the span.
    pub fn line_column(&self) -> (usize, usize) {
        self.file.line_column(self.span.start)
    }

    /// A location inside this one, `span` relative to this span's start.
    pub(crate) fn narrowed(&self, span: Range<usize>) -> Location {
        let start = (self.span.start + span.start).min(self.span.end);
        let end = (self.span.start + span.end).clamp(start, self.span.end);
        Location::new(self.file.clone(), start..end)
    }
}

impl fmt::Display for Location {
    /// `path:line:column`, the form editors and terminals link.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (line, column) = self.line_column();
        write!(f, "{}:{line}:{column}", self.path().display())
    }
}

impl fmt::Debug for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{self} (bytes {:?})", self.span)
    }
}

/// Two locations are equal when they name the same span of the same file.
impl PartialEq for Location {
    fn eq(&self, other: &Self) -> bool {
        self.span == other.span && self.file.path == other.file.path
    }
}

/// Of several locations that together cause an error, the one written
/// lowest in the `extends` chain (the earliest on a tie): where the user
/// last changed something.
pub(crate) fn most_derived<'a>(locations: &[&'a Location]) -> &'a Location {
    let mut best = locations[0];
    for at in &locations[1..] {
        if at.file.extends_depth < best.file.extends_depth {
            best = at;
        }
    }
    best
}

/// A value together with where it was written, for values that a later
/// stage validates (an executor name checked against the linked registry, a
/// task key checked by the executor) and must report with a location.
#[derive(Debug, Clone, PartialEq)]
pub struct Located<T> {
    pub value: T,
    pub at: Location,
}

impl<T> Located<T> {
    pub fn new(value: T, at: Location) -> Self {
        Located { value, at }
    }
}

impl<T> std::ops::Deref for Located<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.value
    }
}

/// Remove `.` and resolvable `..` components, so that displayed paths of an
/// `extends` chain read as the user would write them.
pub(crate) fn normalize(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for component in path.components() {
        match component {
            Component::CurDir => {}
            Component::ParentDir => {
                let last_is_normal =
                    matches!(out.components().next_back(), Some(Component::Normal(_)));
                if last_is_normal {
                    out.pop();
                } else {
                    out.push("..");
                }
            }
            other => out.push(other.as_os_str()),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_and_column_count_characters_from_one() {
        let file = SourceFile::new("p.toml".into(), "a = 1\nname = \"é{x}\"\n".into());
        assert_eq!(file.line_column(0), (1, 1));
        assert_eq!(file.line_column(6), (2, 1));
        // `{` follows the two-byte `é`: byte 16, character column 10.
        let brace = file.text().find('{').unwrap();
        assert_eq!(file.line_column(brace), (2, 10));
        let at = Location::new(file.clone(), 13..20);
        assert_eq!(at.to_string(), "p.toml:2:8");
        assert_eq!(at.raw(), "\"é{x}\"");
        assert_eq!(at.narrowed(1..3).raw(), "é");
    }

    #[test]
    fn the_most_derived_location_is_lowest_in_the_chain() {
        let child = SourceFile::in_chain("child.toml".into(), "x = 1\n".into(), 0);
        let base = SourceFile::in_chain("base.toml".into(), "x = 1\n".into(), 1);
        let in_base = Location::new(base, 0..1);
        let in_child = Location::new(child, 4..5);
        assert_eq!(most_derived(&[&in_base, &in_child]), &in_child);
        assert_eq!(most_derived(&[&in_child, &in_base]), &in_child);
        assert_eq!(most_derived(&[&in_base]), &in_base);
    }

    #[test]
    fn paths_are_normalized_lexically() {
        assert_eq!(
            normalize(Path::new("examples/ablation/../base.toml")),
            PathBuf::from("examples/base.toml")
        );
        assert_eq!(
            normalize(Path::new("./a/./b.toml")),
            PathBuf::from("a/b.toml")
        );
        assert_eq!(
            normalize(Path::new("../up.toml")),
            PathBuf::from("../up.toml")
        );
    }
}
