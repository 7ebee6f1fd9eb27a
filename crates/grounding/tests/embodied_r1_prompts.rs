//! The Embodied-R1 prompts of the text baseline against the Qwen2.5-VL
//! reference fixtures of `pvla-backbone`: the prompt the reference was given
//! is the one `text_baseline::prompt` builds, and Qwen2.5-VL's chat template
//! renders it to the reference text.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../backbone/tests/fixtures/qwen2_5_vl")
}

#[test]
fn the_fixture_prompts_are_embodied_r1_prompts_and_the_chat_is_the_reference_text() {
    use pvla_backbone::qwen2_5_vl::chat::chat_text;
    use pvla_grounding::text_baseline::{Ability, prompt};
    for (name, ability, instruction) in [
        ("case_small", Ability::Rrg, "put carrot on plate"),
        ("case_large", Ability::Reg, "the spoon next to the towel"),
    ] {
        let meta: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(fixtures().join(name).join("reference.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(meta["prompt"], prompt(ability, instruction).as_str());
        // The reference template renders one <|image_pad|> before the processor expands it.
        assert_eq!(
            meta["chat_text"],
            chat_text(meta["prompt"].as_str().unwrap(), 1).as_str()
        );
    }
}
