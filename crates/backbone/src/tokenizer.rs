//! The instruction tokenizer of the embedded backbone.
//!
//! A word-level vocabulary built from the training text and saved next to the
//! weights as a Hugging Face `tokenizer.json` (a `WordLevel` model with a
//! `Lowercase` normalizer and a whitespace-then-regex pre-tokenizer), so the
//! `tokenizers` library, in Rust or Python, reads it and gives the same ids.
//! Text is lower-cased, then splits into pieces: XML-like tags (`<point>`),
//! single digits (so any coordinate is expressible), words, and single
//! punctuation characters; whitespace only separates. Words outside the
//! vocabulary become `<unk>`. Decoding concatenates pieces and re-inserts
//! canonical whitespace (a space after `,` and between words), which is all
//! the Embodied-R1 answer format needs; a Hugging Face decode joins pieces
//! with single spaces instead.

use std::collections::{BTreeMap, HashMap};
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

/// The pre-tokenizer's split, as the Hugging Face regex that matches one
/// piece: a tag, a digit, a word, or any other single character. [`pieces`]
/// is the same split, written out.
const PIECE_PATTERN: &str = r"</?[a-z]+>|[0-9]|[\p{Alphabetic}'_]+|.";

/// Splits text into tokenizer pieces (see the module docs).
pub fn pieces(text: &str) -> Vec<String> {
    let chars: Vec<char> = text.to_lowercase().chars().collect();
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
                out.push(chars[i..=j].iter().collect());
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
            out.push(chars[i..j].iter().collect());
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
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tokenizer {
    tokens: Vec<String>,
    index: HashMap<String, u32>,
}

/// The parts of a Hugging Face `tokenizer.json` this tokenizer writes and
/// reads; the normalizer and pre-tokenizer must be the ones it writes, since
/// [`pieces`] is what encodes.
#[derive(Serialize, Deserialize)]
struct HfTokenizerFile {
    version: String,
    truncation: Option<serde_json::Value>,
    padding: Option<serde_json::Value>,
    added_tokens: Vec<HfAddedToken>,
    normalizer: serde_json::Value,
    pre_tokenizer: serde_json::Value,
    post_processor: Option<serde_json::Value>,
    decoder: Option<serde_json::Value>,
    model: HfWordLevel,
}

#[derive(Serialize, Deserialize)]
struct HfAddedToken {
    id: u32,
    content: String,
    single_word: bool,
    lstrip: bool,
    rstrip: bool,
    normalized: bool,
    special: bool,
}

#[derive(Serialize, Deserialize)]
struct HfWordLevel {
    #[serde(rename = "type")]
    kind: String,
    /// Alphabetical, so a vocabulary always writes the same bytes.
    vocab: BTreeMap<String, u32>,
    unk_token: String,
}

/// The word list of `tokenizer.json` before the Hugging Face format (pvla
/// 0.1 checkpoints): still read, never written.
#[derive(Deserialize)]
struct WordListFile {
    version: u32,
    tokens: Vec<String>,
}

fn normalizer_json() -> serde_json::Value {
    serde_json::json!({"type": "Lowercase"})
}

fn pre_tokenizer_json() -> serde_json::Value {
    serde_json::json!({
        "type": "Sequence",
        "pretokenizers": [
            {"type": "WhitespaceSplit"},
            {"type": "Split", "pattern": {"Regex": PIECE_PATTERN}, "behavior": "Isolated", "invert": false}
        ]
    })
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
        Self { tokens, index }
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

    /// Writes `tokenizer.json` in the Hugging Face format.
    pub fn save(&self, path: &Path) -> Result<()> {
        let file = HfTokenizerFile {
            version: "1.0".into(),
            truncation: None,
            padding: None,
            added_tokens: SPECIALS
                .iter()
                .enumerate()
                .map(|(id, s)| HfAddedToken {
                    id: id as u32,
                    content: s.to_string(),
                    single_word: false,
                    lstrip: false,
                    rstrip: false,
                    normalized: false,
                    special: true,
                })
                .collect(),
            normalizer: normalizer_json(),
            pre_tokenizer: pre_tokenizer_json(),
            post_processor: None,
            decoder: None,
            model: HfWordLevel {
                kind: "WordLevel".into(),
                vocab: self.index.iter().map(|(t, id)| (t.clone(), *id)).collect(),
                unk_token: SPECIALS[UNK as usize].into(),
            },
        };
        let text = serde_json::to_string_pretty(&file).map_err(|e| format_error(path, e))?;
        std::fs::write(path, text).map_err(|e| BackboneError::io(path, e))
    }

    /// Reads `tokenizer.json` (the Hugging Face format this tokenizer
    /// writes, or the older word list), checking that it splits text as
    /// [`pieces`] does, that ids are 0..n without gaps and that the specials
    /// are in place.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| BackboneError::io(path, e))?;
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| format_error(path, e))?;
        let bad = |message: String| BackboneError::Format {
            path: path.to_path_buf(),
            message,
        };
        let tokens = if value.get("version").is_some_and(serde_json::Value::is_u64) {
            let old: WordListFile =
                serde_json::from_value(value).map_err(|e| format_error(path, e))?;
            if old.version != 1 {
                return Err(bad(format!(
                    "word-list tokenizer version {} is not supported (expected 1)",
                    old.version
                )));
            }
            old.tokens
        } else {
            let file: HfTokenizerFile =
                serde_json::from_value(value).map_err(|e| format_error(path, e))?;
            if file.model.kind != "WordLevel" {
                return Err(bad(format!(
                    "`model.type` is {:?}: the embedded backbone reads a WordLevel vocabulary",
                    file.model.kind
                )));
            }
            if file.model.unk_token != SPECIALS[UNK as usize] {
                return Err(bad(format!(
                    "`model.unk_token` is {:?}, expected \"<unk>\"",
                    file.model.unk_token
                )));
            }
            for (field, got, want) in [
                ("normalizer", &file.normalizer, normalizer_json()),
                ("pre_tokenizer", &file.pre_tokenizer, pre_tokenizer_json()),
            ] {
                if *got != want {
                    return Err(bad(format!(
                        "`{field}` is {got}; the embedded backbone splits text with {want}"
                    )));
                }
            }
            let mut tokens = vec![None; file.model.vocab.len()];
            for (token, id) in file.model.vocab {
                match tokens.get_mut(id as usize) {
                    Some(slot @ None) => *slot = Some(token),
                    Some(Some(other)) => {
                        return Err(bad(format!(
                            "`model.vocab`: id {id} is given to both {other:?} and {token:?}"
                        )));
                    }
                    None => {
                        return Err(bad(format!(
                            "`model.vocab`: {token:?} has id {id}, outside 0..{} (ids must have no gaps)",
                            tokens.len()
                        )));
                    }
                }
            }
            // n distinct ids below n fill every slot.
            tokens.into_iter().flatten().collect()
        };
        for (i, s) in SPECIALS.iter().enumerate() {
            if tokens.get(i).map(String::as_str) != Some(*s) {
                return Err(bad(format!(
                    "token {i} must be `{s}`, found {:?}",
                    tokens.get(i)
                )));
            }
        }
        Ok(Self::from_tokens(tokens))
    }
}

fn format_error(path: &Path, e: serde_json::Error) -> BackboneError {
    BackboneError::Format {
        path: path.to_path_buf(),
        message: e.to_string(),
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
        // The word list of earlier checkpoints still reads.
        let words: Vec<&str> = (0..t.vocab_size() as u32)
            .map(|id| t.piece(id).unwrap())
            .collect();
        std::fs::write(
            &p,
            serde_json::json!({"version": 1, "tokens": words}).to_string(),
        )
        .unwrap();
        assert_eq!(Tokenizer::load(&p).unwrap(), t);
        std::fs::write(&p, r#"{"version": 1, "tokens": ["a", "b"]}"#).unwrap();
        let err = Tokenizer::load(&p).unwrap_err().to_string();
        assert!(err.contains("token 0 must be `<pad>`"), "{err}");
        // A Hugging Face file that splits text another way, or with a gap in its ids.
        t.save(&p).unwrap();
        let saved = std::fs::read_to_string(&p).unwrap();
        let mut value: serde_json::Value = serde_json::from_str(&saved).unwrap();
        value["pre_tokenizer"] = serde_json::json!({"type": "Whitespace"});
        std::fs::write(&p, value.to_string()).unwrap();
        let err = Tokenizer::load(&p).unwrap_err().to_string();
        assert!(err.contains("`pre_tokenizer`"), "{err}");
        let mut value: serde_json::Value = serde_json::from_str(&saved).unwrap();
        value["model"]["vocab"]["green"] = serde_json::json!(500);
        std::fs::write(&p, value.to_string()).unwrap();
        let err = Tokenizer::load(&p).unwrap_err().to_string();
        assert!(err.contains("\"green\" has id 500"), "{err}");
    }

    /// The saved file is a real Hugging Face tokenizer: the `tokenizers`
    /// library reads it and encodes every text to the ids this one gives.
    #[test]
    fn hugging_face_tokenizers_reads_the_file_and_agrees() {
        let corpus = [
            "Put the Spoon on the towel.",
            "<answer><point>[[412, 37], [5, 600]]</point></answer>",
            "stack the green block on the yellow block",
            "pick up the eggplant's stem, then place it in the basket",
            "<think>the_left one</think> a<b >c </x1> Ünïcödé wörds",
        ];
        let t = Tokenizer::build(corpus, 1, 200);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("tokenizer.json");
        t.save(&p).unwrap();
        let hf = tokenizers::Tokenizer::from_file(&p).unwrap();
        let probes = corpus.iter().copied().chain([
            "PUT THE CARROT ON THE PLATE",
            "zucchini 42 !?",
            "  <POINT>\t[1,2]\n",
        ]);
        for text in probes {
            let ids = hf.encode(text, false).unwrap().get_ids().to_vec();
            assert_eq!(ids, t.encode(text), "{text:?}");
        }
        assert_eq!(hf.get_vocab_size(true), t.vocab_size());
    }

    proptest::proptest! {
        /// Any text, not only the corpus: tags, digits, words in any case
        /// and script, punctuation and whitespace of every kind.
        #[test]
        fn hugging_face_agrees_on_any_text(text in r"(<|/|>|[A-Za-z]{1,6}|[0-9]|[ \t\n]|[,.!'_\[\]]|\PC){0,40}") {
            let t = Tokenizer::build(["put the carrot on the plate <answer> [1, 2]"], 1, 100);
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("tokenizer.json");
            t.save(&p).unwrap();
            let hf = tokenizers::Tokenizer::from_file(&p).unwrap();
            let ids = hf.encode(text.as_str(), false).unwrap().get_ids().to_vec();
            proptest::prop_assert_eq!(ids, t.encode(&text));
        }
    }
}
