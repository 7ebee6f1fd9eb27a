//! The tokenizer and chat template Embodied-R1 feeds Qwen2.5-VL.
//!
//! Qwen2.5-VL-Instruct's template with one user turn holding one image
//! followed by the prompt, and the assistant turn opened:
//!
//! ```text
//! <|im_start|>system
//! You are a helpful assistant.<|im_end|>
//! <|im_start|>user
//! <|vision_start|><|image_pad|>...<|image_pad|><|vision_end|>{prompt}<|im_end|>
//! <|im_start|>assistant
//! ```
//!
//! with one `<|image_pad|>` per merged visual token, as the reference
//! processor expands it before tokenizing. `tokenizer.json` is read with the
//! `tokenizers` crate, the same library the reference uses.

use std::ops::Range;
use std::path::Path;

use super::config::Qwen25VlConfig;
use crate::error::{BackboneError, Result};

/// The system prompt of Qwen2.5-VL-Instruct's template (Embodied-R1 keeps it).
pub const SYSTEM_PROMPT: &str = "You are a helpful assistant.";
const IM_START: &str = "<|im_start|>";
const IM_END: &str = "<|im_end|>";
const ENDOFTEXT: &str = "<|endoftext|>";
const VISION_START: &str = "<|vision_start|>";
const VISION_END: &str = "<|vision_end|>";
const IMAGE_PAD: &str = "<|image_pad|>";
/// How many FAST action tokens NORA appends to the vocabulary (REFERENCE.md).
pub const FAST_ACTION_TOKENS: u32 = 2048;
/// Tokens that structure the conversation; a prompt holding one would break it.
const STRUCTURAL: [&str; 8] = [
    IM_START,
    IM_END,
    ENDOFTEXT,
    VISION_START,
    VISION_END,
    IMAGE_PAD,
    "<|video_pad|>",
    "<|vision_pad|>",
];

/// The chat text for one image of `image_tokens` merged tokens and a prompt.
pub fn chat_text(prompt: &str, image_tokens: usize) -> String {
    format!(
        "{IM_START}system\n{SYSTEM_PROMPT}{IM_END}\n{IM_START}user\n{VISION_START}{}{VISION_END}{prompt}{IM_END}\n{IM_START}assistant\n",
        IMAGE_PAD.repeat(image_tokens)
    )
}

/// A tokenized chat: ids and where the image and the prompt sit in them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChatTokens {
    /// Token ids of the whole templated conversation.
    pub ids: Vec<u32>,
    /// Positions of the `<|image_pad|>` tokens.
    pub image_range: Range<usize>,
    /// Positions of the prompt's tokens (between `<|vision_end|>` and `<|im_end|>`).
    pub prompt_range: Range<usize>,
}

/// `tokenizer.json` plus the ids of the template's special tokens.
#[derive(Debug, Clone)]
pub struct ChatTokenizer {
    tokenizer: tokenizers::Tokenizer,
    image_pad: u32,
    vision_end: u32,
    im_end: u32,
    stop: Vec<u32>,
}

impl ChatTokenizer {
    /// Loads `tokenizer.json` and checks its special tokens against the model config.
    pub fn from_file(path: &Path, cfg: &Qwen25VlConfig) -> Result<Self> {
        let tokenizer =
            tokenizers::Tokenizer::from_file(path).map_err(|e| BackboneError::Format {
                path: path.to_path_buf(),
                message: format!("cannot load the tokenizer: {e}"),
            })?;
        let id = |token: &str| {
            tokenizer
                .token_to_id(token)
                .ok_or_else(|| BackboneError::Format {
                    path: path.to_path_buf(),
                    message: format!("the tokenizer has no special token {token}"),
                })
        };
        for (token, want) in [
            (IMAGE_PAD, cfg.image_token_id),
            (VISION_START, cfg.vision_start_token_id),
            (VISION_END, cfg.vision_end_token_id),
        ] {
            let got = id(token)?;
            if got != want {
                return Err(BackboneError::Format {
                    path: path.to_path_buf(),
                    message: format!(
                        "{token} has id {got} in the tokenizer but {want} in config.json"
                    ),
                });
            }
        }
        id(IM_START)?;
        let im_end = id(IM_END)?;
        let stop = vec![im_end, id(ENDOFTEXT)?];
        Ok(Self {
            image_pad: cfg.image_token_id,
            vision_end: cfg.vision_end_token_id,
            im_end,
            stop,
            tokenizer,
        })
    }

    /// The ids of NORA's 2048 FAST action tokens `<robot_action_0>` ..
    /// `<robot_action_2047>`, which must be consecutive and inside the
    /// model's `vocab_size` embedding rows (151665..153712 in NORA's
    /// tokenizer; the ids are read, not assumed).
    pub fn action_tokens(&self, path: &Path, vocab_size: usize) -> Result<Range<u32>> {
        let format = |message: String| BackboneError::Format {
            path: path.to_path_buf(),
            message,
        };
        let first = self
            .tokenizer
            .token_to_id("<robot_action_0>")
            .ok_or_else(|| {
                format(format!(
                    "a NORA-1.5 tokenizer has the {FAST_ACTION_TOKENS} FAST action tokens <robot_action_N>; this one has no <robot_action_0>"
                ))
            })?;
        for n in 1..FAST_ACTION_TOKENS {
            let token = format!("<robot_action_{n}>");
            match self.tokenizer.token_to_id(&token) {
                Some(id) if id == first + n => {}
                Some(id) => {
                    return Err(format(format!(
                        "{token} has id {id}; the action tokens must follow <robot_action_0> ({first}) in order, so {}",
                        first + n
                    )));
                }
                None => {
                    return Err(format(format!(
                        "{token} is missing (NORA's FAST tokens are <robot_action_0> .. <robot_action_{}>)",
                        FAST_ACTION_TOKENS - 1
                    )));
                }
            }
        }
        let end = first + FAST_ACTION_TOKENS;
        if end as usize > vocab_size {
            return Err(format(format!(
                "the action tokens end at id {} but the model's vocab_size is {vocab_size}: the embeddings were not extended",
                end - 1
            )));
        }
        Ok(first..end)
    }

    /// The ids that end an answer (`<|im_end|>`, `<|endoftext|>`).
    pub fn stop_tokens(&self) -> &[u32] {
        &self.stop
    }

    /// Tokenizes the templated conversation for one image and one prompt.
    pub fn encode_chat(&self, prompt: &str, image_tokens: usize) -> Result<ChatTokens> {
        if let Some(token) = STRUCTURAL.iter().find(|t| prompt.contains(**t)) {
            return Err(BackboneError::Unsupported(format!(
                "the prompt contains the special token {token}, which the chat template places itself: {prompt:?}"
            )));
        }
        let text = chat_text(prompt, image_tokens);
        let ids = self
            .tokenizer
            .encode(text.as_str(), true)
            .map_err(|e| BackboneError::Unsupported(format!("cannot tokenize the prompt: {e}")))?
            .get_ids()
            .to_vec();
        let start = ids.iter().position(|&t| t == self.image_pad);
        let count = ids.iter().filter(|&&t| t == self.image_pad).count();
        let image_range = match start {
            Some(s)
                if count == image_tokens
                    && ids[s..s + count].iter().all(|&t| t == self.image_pad) =>
            {
                s..s + count
            }
            _ => {
                return Err(BackboneError::Unsupported(format!(
                    "the tokenizer did not keep the {image_tokens} <|image_pad|> tokens together (found {count})"
                )));
            }
        };
        let vision_end = image_range.end;
        if ids.get(vision_end) != Some(&self.vision_end) {
            return Err(BackboneError::Unsupported(
                "the templated prompt lost its <|vision_end|> token".into(),
            ));
        }
        let prompt_end = ids[vision_end..]
            .iter()
            .position(|&t| t == self.im_end)
            .map(|p| vision_end + p)
            .ok_or_else(|| {
                BackboneError::Unsupported("the templated prompt has no <|im_end|>".into())
            })?;
        Ok(ChatTokens {
            prompt_range: vision_end + 1..prompt_end,
            image_range,
            ids,
        })
    }

    /// Decodes generated ids, dropping special tokens.
    pub fn decode(&self, ids: &[u32]) -> Result<String> {
        self.tokenizer
            .decode(ids, true)
            .map_err(|e| BackboneError::Unsupported(format!("cannot decode tokens {ids:?}: {e}")))
    }
}
