//! Query templates: the text a slot sends to the backbone, built from the
//! episode.
//!
//! The paper builds one query per slot, `q_pick = T_pick(instruction,
//! source)` and `q_place = T_place(instruction, goal)`. A template is a
//! string with `{variable}` placeholders; `{{` and `}}` stand for literal
//! braces. Variables are `instruction`, `source`, `goal` and any task field
//! the pipeline declares in `[contract] task_fields`. Templates are parsed
//! when the pipeline is loaded, so an unknown variable or an unbalanced brace
//! is reported at its span before anything runs; rendering checks only that
//! the episode supplies every value.
//!
//! ```
//! use std::collections::BTreeMap;
//! use pvla_contracts::template::{QueryTemplate, QueryValues};
//!
//! let t = QueryTemplate::parse("pick up the {source}", &["instruction", "source", "goal"]).unwrap();
//! let fields = BTreeMap::from([("source".to_string(), "spoon".to_string())]);
//! assert_eq!(t.render(&QueryValues::new("put the spoon on the towel", &fields)).unwrap(),
//!            "pick up the spoon");
//! ```

use std::collections::BTreeMap;
use std::ops::Range;

use crate::error::ContractsError;
use crate::execution::Observation;

/// Variables every episode provides.
pub const BUILTIN_VARIABLES: [&str; 3] = ["instruction", "source", "goal"];

/// The paper's `T_pick(instruction, source)`, used when a slot named `pick`
/// gives no template. Task fields are noun phrases with their article, as
/// Bridge instructions write them (`source = "the spoon"`).
pub const DEFAULT_PICK_TEMPLATE: &str = "{instruction}. Pick up {source}.";

/// The paper's `T_place(instruction, goal)`, used when a slot named `place`
/// gives no template.
pub const DEFAULT_PLACE_TEMPLATE: &str = "{instruction}. Place it on {goal}.";

/// The default template of a slot, by slot name.
pub fn default_template(slot: &str) -> Option<&'static str> {
    match slot {
        "pick" => Some(DEFAULT_PICK_TEMPLATE),
        "place" => Some(DEFAULT_PLACE_TEMPLATE),
        _ => None,
    }
}

/// One piece of a parsed template.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TemplatePart {
    Literal(String),
    /// A `{name}` placeholder; `span` is the byte range of `name` in the
    /// template text.
    Variable {
        name: String,
        span: Range<usize>,
    },
}

/// A parsed query template.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct QueryTemplate {
    text: String,
    parts: Vec<TemplatePart>,
}

/// Why a template did not parse, with the byte span in the template text.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TemplateSyntaxError {
    pub message: String,
    pub span: Range<usize>,
}

impl QueryTemplate {
    /// Parse `text`, accepting only the variables in `known`.
    pub fn parse(text: &str, known: &[&str]) -> Result<Self, ContractsError> {
        Self::parse_spanned(text, known).map_err(|e| ContractsError::Template {
            template: text.to_string(),
            message: e.message,
            offset: e.span.start,
        })
    }

    /// Like [`QueryTemplate::parse`], with the error's span in the text, for
    /// callers that map it into a file.
    pub fn parse_spanned(text: &str, known: &[&str]) -> Result<Self, TemplateSyntaxError> {
        // A query of nothing but spaces conditions the head on nothing: the
        // slot would read whatever the image alone suggests.
        if text.trim().is_empty() {
            return Err(TemplateSyntaxError {
                message: "empty query template: a slot's query must say what to ground (omit `template` for the default)".into(),
                span: 0..text.len(),
            });
        }
        let mut parts = Vec::new();
        let mut literal = String::new();
        let mut chars = text.char_indices().peekable();
        while let Some((i, c)) = chars.next() {
            match c {
                '{' if chars.peek().map(|&(_, n)| n) == Some('{') => {
                    chars.next();
                    literal.push('{');
                }
                '}' if chars.peek().map(|&(_, n)| n) == Some('}') => {
                    chars.next();
                    literal.push('}');
                }
                '}' => {
                    return Err(TemplateSyntaxError {
                        message: "unmatched `}` (write `}}` for a literal brace)".into(),
                        span: i..i + 1,
                    });
                }
                '{' => {
                    let start = i + 1;
                    let Some(end) = text[start..].find(['}', '{']).map(|o| start + o) else {
                        return Err(TemplateSyntaxError {
                            message: "unclosed `{` (write `{{` for a literal brace)".into(),
                            span: i..text.len(),
                        });
                    };
                    if text.as_bytes()[end] == b'{' {
                        return Err(TemplateSyntaxError {
                            message:
                                "unclosed `{` before the next `{` (write `{{` for a literal brace)"
                                    .into(),
                            span: i..end,
                        });
                    }
                    let name = &text[start..end];
                    if !is_identifier(name) {
                        return Err(TemplateSyntaxError {
                            message: format!(
                                "`{{{name}}}` is not a variable: a name is letters, digits and `_`, not starting with a digit"
                            ),
                            span: if name.is_empty() {
                                i..end + 1
                            } else {
                                start..end
                            },
                        });
                    }
                    if !known.contains(&name) {
                        return Err(TemplateSyntaxError {
                            message: format!(
                                "unknown template variable `{name}`; known variables: {}",
                                known.join(", ")
                            ),
                            span: start..end,
                        });
                    }
                    if !literal.is_empty() {
                        parts.push(TemplatePart::Literal(std::mem::take(&mut literal)));
                    }
                    parts.push(TemplatePart::Variable {
                        name: name.to_string(),
                        span: start..end,
                    });
                    while chars.peek().is_some_and(|&(j, _)| j <= end) {
                        chars.next();
                    }
                }
                c => literal.push(c),
            }
        }
        if !literal.is_empty() {
            parts.push(TemplatePart::Literal(literal));
        }
        Ok(QueryTemplate {
            text: text.to_string(),
            parts,
        })
    }

    /// The template as written.
    pub fn text(&self) -> &str {
        &self.text
    }

    pub fn parts(&self) -> &[TemplatePart] {
        &self.parts
    }

    /// Names of the variables used, in order of first use.
    pub fn variables(&self) -> Vec<&str> {
        let mut names: Vec<&str> = Vec::new();
        for part in &self.parts {
            if let TemplatePart::Variable { name, .. } = part
                && !names.contains(&name.as_str())
            {
                names.push(name);
            }
        }
        names
    }

    /// Fill in the variables; a variable the episode lacks is an error.
    pub fn render(&self, values: &QueryValues<'_>) -> Result<String, ContractsError> {
        let mut out = String::with_capacity(self.text.len());
        for part in &self.parts {
            match part {
                TemplatePart::Literal(s) => out.push_str(s),
                TemplatePart::Variable { name, .. } => match values.get(name) {
                    Some(v) => out.push_str(v),
                    None => {
                        return Err(ContractsError::MissingTemplateValue {
                            template: self.text.clone(),
                            variable: name.clone(),
                        });
                    }
                },
            }
        }
        Ok(out)
    }
}

pub(crate) fn is_identifier(name: &str) -> bool {
    let mut chars = name.chars();
    chars
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// The values a template draws from one episode: the instruction, and the
/// task fields (`source`, `goal`, and any declared field).
#[derive(Debug, Clone, Copy)]
pub struct QueryValues<'a> {
    instruction: &'a str,
    fields: &'a BTreeMap<String, String>,
}

impl<'a> QueryValues<'a> {
    pub fn new(instruction: &'a str, fields: &'a BTreeMap<String, String>) -> Self {
        QueryValues {
            instruction,
            fields,
        }
    }

    pub fn from_observation(observation: &'a Observation) -> Self {
        QueryValues::new(&observation.instruction, &observation.fields)
    }

    pub fn get(&self, name: &str) -> Option<&'a str> {
        if name == "instruction" {
            Some(self.instruction)
        } else {
            self.fields.get(name).map(String::as_str)
        }
    }
}

/// Map a byte offset in a TOML string's value to the byte offset in its
/// source text (`raw`, quotes included), so a template error's caret lands
/// under the variable in the file. `None` when `raw` is not a string literal
/// this function can follow.
pub(crate) fn offset_in_literal(raw: &str, value_offset: usize) -> Option<usize> {
    let (open, escapes) = if raw.starts_with("\"\"\"") {
        (3, true)
    } else if raw.starts_with("'''") {
        (3, false)
    } else if raw.starts_with('"') {
        (1, true)
    } else if raw.starts_with('\'') {
        (1, false)
    } else {
        return None;
    };
    let mut pos = open;
    // A newline right after a multi-line opening delimiter is not part of the value.
    if open == 3 {
        if raw[pos..].starts_with("\r\n") {
            pos += 2;
        } else if raw[pos..].starts_with('\n') {
            pos += 1;
        }
    }
    let bytes = raw.as_bytes();
    let mut value_pos = 0;
    while value_pos < value_offset {
        if pos >= raw.len() {
            return None;
        }
        if escapes && bytes[pos] == b'\\' {
            let next = *bytes.get(pos + 1)?;
            let (raw_len, value_len) = match next {
                b'u' => (6, decoded_len(raw.get(pos + 2..pos + 6)?)?),
                b'U' => (10, decoded_len(raw.get(pos + 2..pos + 10)?)?),
                b'b' | b't' | b'n' | b'f' | b'r' | b'"' | b'\\' | b'e' => (2, 1),
                b'x' => (4, decoded_len(raw.get(pos + 2..pos + 4)?)?),
                // A line-ending backslash in a multi-line string: skip the
                // newline and the whitespace after it.
                _ => {
                    let rest = &raw[pos + 1..];
                    let skipped = rest.len() - rest.trim_start().len();
                    (1 + skipped, 0)
                }
            };
            pos += raw_len;
            value_pos += value_len;
        } else {
            let c = raw[pos..].chars().next()?;
            pos += c.len_utf8();
            value_pos += c.len_utf8();
        }
    }
    (value_pos == value_offset).then_some(pos)
}

fn decoded_len(hex: &str) -> Option<usize> {
    let code = u32::from_str_radix(hex, 16).ok()?;
    char::from_u32(code).map(char::len_utf8)
}

#[cfg(test)]
mod tests {
    use super::*;

    const KNOWN: &[&str] = &["instruction", "source", "goal", "color"];

    fn values(fields: &[(&str, &str)]) -> BTreeMap<String, String> {
        fields
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    #[test]
    fn renders_variables_and_literals() {
        let t = QueryTemplate::parse("{instruction}: pick up the {color} {source}", KNOWN).unwrap();
        assert_eq!(t.variables(), ["instruction", "color", "source"]);
        let fields = values(&[("source", "block"), ("color", "green")]);
        let text = t.render(&QueryValues::new("stack", &fields)).unwrap();
        assert_eq!(text, "stack: pick up the green block");
    }

    #[test]
    fn escaped_braces_are_literal() {
        let t = QueryTemplate::parse("{{x}} {source} }}{{", KNOWN).unwrap();
        let fields = values(&[("source", "cup")]);
        assert_eq!(
            t.render(&QueryValues::new("", &fields)).unwrap(),
            "{x} cup }{"
        );
        assert_eq!(t.variables(), ["source"]);
    }

    #[test]
    fn unknown_variable_points_at_its_name() {
        let err = QueryTemplate::parse_spanned("pick up the {sauce} now", KNOWN).unwrap_err();
        assert_eq!(err.span, 13..18);
        assert!(
            err.message.contains("unknown template variable `sauce`"),
            "{}",
            err.message
        );
        assert!(
            err.message.contains("source"),
            "lists known variables: {}",
            err.message
        );
    }

    #[test]
    fn unbalanced_braces_are_errors() {
        let err = QueryTemplate::parse_spanned("pick up {source", KNOWN).unwrap_err();
        assert!(err.message.contains("unclosed `{`"));
        assert_eq!(err.span.start, 8);
        let err = QueryTemplate::parse_spanned("pick } up", KNOWN).unwrap_err();
        assert!(err.message.contains("unmatched `}`"));
        assert_eq!(err.span, 5..6);
        let err = QueryTemplate::parse_spanned("a {b {source}", KNOWN).unwrap_err();
        assert!(err.message.contains("unclosed `{`"));
        assert_eq!(err.span.start, 2);
        let err = QueryTemplate::parse_spanned("a {} b", KNOWN).unwrap_err();
        assert!(err.message.contains("not a variable"));
        let err = QueryTemplate::parse_spanned("a {two words} b", KNOWN).unwrap_err();
        assert_eq!(err.span, 3..12);
    }

    #[test]
    fn rendering_without_a_value_is_an_error() {
        let t = QueryTemplate::parse("place on the {goal}", KNOWN).unwrap();
        let fields = values(&[("source", "spoon")]);
        let err = t.render(&QueryValues::new("put", &fields)).unwrap_err();
        assert!(
            matches!(&err, ContractsError::MissingTemplateValue { variable, .. } if variable == "goal"),
            "{err}"
        );
        assert!(err.to_string().contains("`goal`"));
    }

    #[test]
    fn default_templates_follow_the_paper() {
        let pick = QueryTemplate::parse(default_template("pick").unwrap(), KNOWN).unwrap();
        assert_eq!(pick.variables(), ["instruction", "source"]);
        let place = QueryTemplate::parse(default_template("place").unwrap(), KNOWN).unwrap();
        assert_eq!(place.variables(), ["instruction", "goal"]);
        assert_eq!(default_template("push"), None);
    }

    #[test]
    fn literal_offsets_follow_escapes() {
        // value `a"b{x}` written as "a\"b{x}": `{` is at value offset 3.
        let raw = r#""a\"b{x}""#;
        assert_eq!(offset_in_literal(raw, 3), Some(5));
        assert_eq!(&raw[5..6], "{");
        // \u00e9 is one 2-byte char in the value.
        let raw = r#""\u00e9{x}""#;
        assert_eq!(offset_in_literal(raw, 2), Some(7));
        assert_eq!(offset_in_literal("'a{x}'", 1), Some(2));
        assert_eq!(offset_in_literal("'''\nab{x}'''", 2), Some(6));
        assert_eq!(offset_in_literal("[1]", 0), None);
    }
}
