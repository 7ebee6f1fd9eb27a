//! The error type of this crate.
//!
//! Errors found in a pipeline file are [`ContractsError::Pipeline`]: a
//! message plus the [`Location`] of the offending value, rendered by miette
//! as `file:line:column` with the line and a caret under the span. Errors of
//! the programmatic API (a template rendered without a value, a slot bound
//! to an incompatible head) have their own variants and name their values.

use std::fmt;
use std::path::PathBuf;

use miette::{Diagnostic, LabeledSpan, SourceCode};

use crate::kinds::GeometryKind;
use crate::source::Location;

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
pub enum ContractsError {
    /// The top-level pipeline file could not be read.
    #[error("cannot read pipeline file `{}`: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An error at a place in a pipeline file.
    #[error("{0}")]
    Pipeline(Box<PipelineDiagnostic>),
    /// A query template failed to parse (outside a pipeline file; inside one,
    /// the loader reports it as [`ContractsError::Pipeline`] at the span).
    #[error("invalid query template `{template}`: {message} (at byte {offset})")]
    Template {
        template: String,
        message: String,
        offset: usize,
    },
    /// A template was rendered for an episode that lacks one of its variables.
    #[error(
        "query template `{template}` uses `{{{variable}}}`, but the episode has no value for `{variable}`"
    )]
    MissingTemplateValue { template: String, variable: String },
    /// A slot bound to a head that cannot provide what it consumes.
    #[error(
        "slot `{slot}` consumes a {consumed}, but head `{head}` emits a {emitted}{}",
        consumption_hint(*consumed)
    )]
    KindMismatch {
        slot: String,
        head: String,
        consumed: GeometryKind,
        emitted: GeometryKind,
    },
    /// An image whose buffer does not match its size, or a resize to zero.
    #[error("invalid image: {0}")]
    Image(String),
}

/// What a slot of the given kind accepts, for the mismatch message.
fn consumption_hint(consumed: GeometryKind) -> &'static str {
    match consumed {
        GeometryKind::Point => " (a point slot accepts a point, or a heatmap through its peak)",
        GeometryKind::Heatmap => " (a heatmap slot accepts only a heatmap)",
        GeometryKind::Trajectory => " (a trajectory slot needs a trajectory)",
    }
}

/// An error at a span of a pipeline file.
#[derive(Debug)]
pub struct PipelineDiagnostic {
    pub message: String,
    pub at: Location,
    /// Short text printed under the caret.
    pub label: Option<String>,
    pub help: Option<String>,
}

impl PipelineDiagnostic {
    pub fn new(at: Location, message: impl Into<String>) -> Self {
        PipelineDiagnostic {
            message: message.into(),
            at,
            label: None,
            help: None,
        }
    }

    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = Some(label.into());
        self
    }

    pub fn with_help(mut self, help: impl Into<String>) -> Self {
        self.help = Some(help.into());
        self
    }
}

impl fmt::Display for PipelineDiagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl From<PipelineDiagnostic> for ContractsError {
    fn from(diagnostic: PipelineDiagnostic) -> Self {
        ContractsError::Pipeline(Box::new(diagnostic))
    }
}

impl ContractsError {
    /// An error at `at` with `message`; see [`PipelineDiagnostic`] for labels
    /// and help.
    pub fn at(at: &Location, message: impl Into<String>) -> Self {
        PipelineDiagnostic::new(at.clone(), message).into()
    }

    /// Where in a pipeline file the error is, when it is in one.
    pub fn location(&self) -> Option<&Location> {
        match self {
            ContractsError::Pipeline(diagnostic) => Some(&diagnostic.at),
            _ => None,
        }
    }
}

impl Diagnostic for ContractsError {
    fn help<'a>(&'a self) -> Option<Box<dyn fmt::Display + 'a>> {
        match self {
            ContractsError::Pipeline(diagnostic) => diagnostic
                .help
                .as_ref()
                .map(|h| Box::new(h) as Box<dyn fmt::Display>),
            _ => None,
        }
    }

    fn source_code(&self) -> Option<&dyn SourceCode> {
        match self {
            ContractsError::Pipeline(diagnostic) => Some(diagnostic.at.file().named()),
            _ => None,
        }
    }

    fn labels(&self) -> Option<Box<dyn Iterator<Item = LabeledSpan> + '_>> {
        match self {
            ContractsError::Pipeline(diagnostic) => {
                let span = diagnostic.at.span();
                let label = LabeledSpan::new(
                    diagnostic.label.clone(),
                    span.start,
                    span.end.saturating_sub(span.start),
                );
                Some(Box::new(std::iter::once(label)))
            }
            _ => None,
        }
    }
}
