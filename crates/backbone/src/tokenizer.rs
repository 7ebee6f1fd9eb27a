//! The instruction tokenizer of the embedded backbone.
//!
//! A word-level vocabulary built from the training text and saved next to the
//! weights (`tokenizer.json`). Text splits into pieces: XML-like tags
//! (`<point>`), single digits (so any coordinate is expressible), lower-cased
//! words, and single punctuation characters; whitespace only separates.
//! Words outside the vocabulary become `<unk>`. Decoding concatenates pieces
//! and re-inserts canonical whitespace (a space after `,` and between words),
//! which is all the Embodied-R1 answer format needs.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{BackboneError, Result};

/// Padding token id.
pub const PAD: u32 = 0;
/// Unknown-word token id.
pub const UNK: u32 = 1;
/// Beginning of the answer.
pub const BOS: u32 = 2;
/// End of the answer.
pub const EOS: u32 = 3;

const SPECIALS: [&str; 4] = ["<pad>", "<unk>", "<bos>", "<eos>"];
/// Pieces every vocabulary holds so that any Embodied-R1 answer can be written.
const FORMAT_PIECES: [&str; 20] = [
    "<answer>",
    "</answer>",
    "<point>",
    "</point>",
    "<think>",
    "</think>",
    "[",
    "]",
    ",",
    ".",
    "0",
    "1",
    "2",
    "3",
    "4",
    "5",
    "6",
    "7",
    "8",
    "9",
];

/// Splits text into tokenizer pieces (see the module docs).
pub fn pieces(text: &str) -> Vec<String> {
    let chars: Vec<char> = text.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if c.is_whitespace() {
            i += 1;
        } else if c == '<' {
            // A tag is `<`, optional `/`, letters, `>`; anything else is punctuation.
            let mut j = i + 1;
            if j < chars.len() && chars[j] == '/' {
                j += 1;
            }
            let start = j;
            while j < chars.len() && chars[j].is_ascii_alphabetic() {
                j += 1;
            }
            if j > start && j < chars.len() && chars[j] == '>' {
                out.push(chars[i..=j].iter().collect::<String>().to_lowercase());
                i = j + 1;
            } else {
                out.push("<".to_string());
                i += 1;
            }
        } else if c.is_ascii_digit() {
            out.push(c.to_string());
            i += 1;
        } else if c.is_alphabetic() || c == '\'' || c == '_' {
            let mut j = i;
            while j < chars.len()
                && (chars[j].is_alphabetic() || chars[j] == '\'' || chars[j] == '_')
            {
                j += 1;
            }
            out.push(chars[i..j].iter().collect::<String>().to_lowercase());
            i = j;
        } else {
            out.push(c.to_string());
            i += 1;
        }
    }
    out
}

fn is_wordlike(piece: &str) -> bool {
    piece
        .chars()
        .next()
        .is_some_and(|c| c.is_alphabetic() || c == '\'' || c == '_')
}

/// A word-level vocabulary with `<unk>` handling.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Tokenizer {
    /// Format version of `tokenizer.json`.
    pub version: u32,
    tokens: Vec<String>,
    #[serde(skip)]
    index: HashMap<String, u32>,
}

impl Tokenizer {
    /// Builds the vocabulary from a training corpus: specials, the answer
    /// format pieces, then every piece seen at least `min_count` times, most
    /// frequent first (ties alphabetical), up to `max_size` tokens in all.
    pub fn build<'a>(
        corpus: impl IntoIterator<Item = &'a str>,
        min_count: usize,
        max_size: usize,
    ) -> Self {
        let mut counts: HashMap<String, usize> = HashMap::new();
        for text in corpus {
            for p in pieces(text) {
                *counts.entry(p).or_default() += 1;
            }
        }
        let mut tokens: Vec<String> = SPECIALS
            .iter()
            .chain(FORMAT_PIECES.iter())
            .map(|s| s.to_string())
            .collect();
        let mut words: Vec<(String, usize)> = counts
            .into_iter()
            .filter(|(w, c)| *c >= min_count.max(1) && !tokens.contains(w))
            .collect();
        words.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        for (w, _) in words {
            if tokens.len() >= max_size {
                break;
            }
            tokens.push(w);
        }
        Self::from_tokens(tokens)
    }

    fn from_tokens(tokens: Vec<String>) -> Self {
        let index = tokens
            .iter()
            .enumerate()
            .map(|(i, t)| (t.clone(), i as u32))
            .collect();
        Self {
            version: 1,
            tokens,
            index,
        }
    }

    /// Number of tokens, the size of the embedding table and LM head.
    pub fn vocab_size(&self) -> usize {
        self.tokens.len()
    }

    /// Token ids of `text`; unknown pieces map to [`UNK`].
    pub fn encode(&self, text: &str) -> Vec<u32> {
        pieces(text)
            .iter()
            .map(|p| self.index.get(p).copied().unwrap_or(UNK))
            .collect()
    }

    /// The piece of one id, or `None` if out of range.
    pub fn piece(&self, id: u32) -> Option<&str> {
        self.tokens.get(id as usize).map(String::as_str)
    }

    /// Text of a token sequence, stopping at [`EOS`], skipping pad and bos.
    pub fn decode(&self, ids: &[u32]) -> String {
        let mut out = String::new();
        let mut prev: Option<&str> = None;
        for &id in ids {
            if id == EOS {
                break;
            }
            if id == PAD || id == BOS {
                continue;
            }
            let p = self.piece(id).unwrap_or("<unk>");
            if let Some(q) = prev
                && (q == "," || (is_wordlike(q) && is_wordlike(p)))
            {
                out.push(' ');
            }
            out.push_str(p);
            prev = Some(p);
        }
        out
    }

    /// Writes `tokenizer.json`.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(|e| BackboneError::Format {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        std::fs::write(path, text).map_err(|e| BackboneError::io(path, e))
    }

    /// Reads `tokenizer.json`, checking the version and that the specials are in place.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| BackboneError::io(path, e))?;
        let raw: Tokenizer = serde_json::from_str(&text).map_err(|e| BackboneError::Format {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        if raw.version != 1 {
            return Err(BackboneError::Format {
                path: path.to_path_buf(),
                message: format!(
                    "tokenizer version {} is not supported (expected 1)",
                    raw.version
                ),
            });
        }
        for (i, s) in SPECIALS.iter().enumerate() {
            if raw.tokens.get(i).map(String::as_str) != Some(*s) {
                return Err(BackboneError::Format {
                    path: path.to_path_buf(),
                    message: format!("token {i} must be `{s}`, found {:?}", raw.tokens.get(i)),
                });
            }
        }
        Ok(Self::from_tokens(raw.tokens))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pieces_split_tags_digits_words_punctuation() {
        assert_eq!(
            pieces("<answer><point>[[12, 3]]</point></answer> Put carrot"),
            vec![
                "<answer>",
                "<point>",
                "[",
                "[",
                "1",
                "2",
                ",",
                "3",
                "]",
                "]",
                "</point>",
                "</answer>",
                "put",
                "carrot"
            ]
        );
        assert_eq!(pieces("a<b"), vec!["a", "<", "b"]);
    }

    #[test]
    fn unknown_words_map_to_unk_and_round_trip_answers() {
        let t = Tokenizer::build(["put carrot on plate"], 1, 100);
        let ids = t.encode("put zucchini on plate");
        assert_eq!(ids[1], UNK);
        assert_ne!(ids[0], UNK);
        let answer = "<answer><point>[[12, 34], [5, 6]]</point></answer>";
        assert_eq!(t.decode(&t.encode(answer)), answer);
        assert_eq!(
            t.decode(&t.encode("put carrot on plate")),
            "put carrot on plate"
        );
    }

    #[test]
    fn save_load_round_trip_and_bad_file_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("tokenizer.json");
        let t = Tokenizer::build(["stack the green block"], 1, 100);
        t.save(&p).unwrap();
        assert_eq!(Tokenizer::load(&p).unwrap(), t);
        std::fs::write(&p, r#"{"version": 1, "tokens": ["a", "b"]}"#).unwrap();
        let err = Tokenizer::load(&p).unwrap_err().to_string();
        assert!(err.contains("token 0 must be `<pad>`"), "{err}");
    }
}
