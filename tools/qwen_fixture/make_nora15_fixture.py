#!/usr/bin/env python3
"""A tiny NORA-1.5 checkpoint for the Rust Qwen2.5-VL loader (crates/backbone).

NORA-1.5 (declare-lab/nora-1.5, class `VLAWithExpert` in its
inference/modelling_expert.py) is saved by `PyTorchModelHubMixin`: one
`model.safetensors` with the module's state dict and a `config.json` holding
the wrapper's constructor arguments, not a model config. The state dict has
the VLM (a `Qwen2_5_VLForConditionalGeneration`, transformers 4.54 names)
under `vlm.`, the flow-matching action expert (a Qwen2.5 text model at
0.375x width with 6 heads, no token embedding) under `action_expert.`, and
four projections (`action_in_proj`, `action_out_proj`, `action_time_mlp_in`,
`action_time_mlp_out`). NORA's tokenizer appends 2048 FAST action tokens
`<robot_action_N>` after Qwen's special tokens (ids 151665..153712 there),
and the embedding is extended to match.

This script builds that layout at toy size with transformers alone (the
wrapper class is not imported: its module needs tensorflow and dlimp; the
layout is rebuilt with the same attribute names and shapes):

* model_nora15/: `config.json` (wrapper arguments), `model.safetensors`
  (bf16, the VLM of make_fixture.py's tiny config with the vocabulary
  extended, plus a random action expert), and `vlm/` with the VLM's
  config.json (flat 4.5x layout), tokenizer.json, preprocessor_config.json
  (what the hint of the Rust loader says to download from
  declare-lab/nora-long and declare-lab/nora);
* case_nora15/: a 112x112 image and a NORA-style instruction, with what the
  reference VLM computes (as make_fixture.py's cases).

Run with the environment of make_fixture.py:

    /tmp/qwenpy/bin/python tools/qwen_fixture/make_nora15_fixture.py
"""

import json
import math
import sys
from pathlib import Path

import torch
from safetensors.torch import save_file
from transformers import Qwen2_5_VLForConditionalGeneration
from transformers.models.qwen2_5_vl.modeling_qwen2_5_vl import Qwen2_5_VLTextModel

sys.path.insert(0, str(Path(__file__).resolve().parent))
from make_fixture import (  # noqa: E402
    OUT,
    SPECIAL,
    build_tokenizer,
    legacy_config,
    make_image,
    make_processor,
    randomize,
    record_case,
    tiny_config,
    write_tokenizer_files,
)

SEED = 20261216
FAST_TOKENS = 2048
# VLAWithExpert's constructor defaults, as its config.json records them.
WRAPPER_ARGS = {
    "vlm_model_id": "declare-lab/nora-long",
    "processor_id": "declare-lab/nora",
    "fast_tokenizer_id": "physical-intelligence/fast",
    "lm_expert_width_multiplier": 0.375,
    "lm_expert_num_attention_head": 6,
    "action_chunk_length": 5,
    "action_dim": 7,
}


def expert_intermediate_size(hidden: int, multiplier: int = 4, multiple_of: int = 256) -> int:
    """NORA-1.5's get_intermediate_size (SwiGLU sizing rounded up to 256)."""
    h = int(multiplier * int(2 * hidden / 3))
    return multiple_of * ((h + multiple_of - 1) // multiple_of)


class NoraLayout(torch.nn.Module):
    """The attribute names and shapes of VLAWithExpert, nothing else."""

    def __init__(self, vlm: Qwen2_5_VLForConditionalGeneration):
        super().__init__()
        self.vlm = vlm
        text = vlm.config.text_config
        cfg = type(text)(**text.to_dict())
        width = int(text.hidden_size * WRAPPER_ARGS["lm_expert_width_multiplier"])
        cfg.hidden_size = width
        cfg.intermediate_size = expert_intermediate_size(width)
        cfg.num_attention_heads = WRAPPER_ARGS["lm_expert_num_attention_head"]
        cfg.head_dim = width // cfg.num_attention_heads
        self.action_expert = Qwen2_5_VLTextModel._from_config(cfg, dtype=torch.float32)
        self.action_expert.embed_tokens = None
        dim = WRAPPER_ARGS["action_dim"]
        self.action_in_proj = torch.nn.Linear(dim, width)
        self.action_out_proj = torch.nn.Linear(width, dim)
        self.action_time_mlp_in = torch.nn.Linear(2 * width, width)
        self.action_time_mlp_out = torch.nn.Linear(width, width)


def main() -> None:
    torch.manual_seed(SEED)
    tok = build_tokenizer()
    tok.add_tokens([f"<robot_action_{n}>" for n in range(FAST_TOKENS)])
    ids = {s: tok.token_to_id(s) for s in SPECIAL}
    first = tok.token_to_id("<robot_action_0>")
    assert first == max(ids.values()) + 1, "the action tokens follow the special tokens"
    vocab_size = int(math.ceil(tok.get_vocab_size() / 64.0) * 64)

    cfg = tiny_config(ids, vocab_size)
    vlm = Qwen2_5_VLForConditionalGeneration._from_config(cfg, attn_implementation="eager", dtype=torch.float32)
    vlm.eval()
    wrapper = NoraLayout(vlm)
    randomize(wrapper)
    # bf16 as NORA-1.5 ships; the reference runs on the rounded weights.
    with torch.no_grad():
        for p in wrapper.parameters():
            p.copy_(p.to(torch.bfloat16).to(torch.float32))

    out = OUT / "model_nora15"
    (out / "vlm").mkdir(parents=True, exist_ok=True)
    # The tied LM head is the embedding; the mixin's save keeps one copy.
    state = {k: v.detach().to(torch.bfloat16).contiguous() for k, v in wrapper.state_dict().items()}
    state.pop("vlm.lm_head.weight")
    save_file(state, str(out / "model.safetensors"), metadata={"format": "pt"})
    (out / "config.json").write_text(json.dumps(WRAPPER_ARGS, indent=2) + "\n")
    (out / "vlm" / "config.json").write_text(json.dumps(legacy_config(cfg, ids), indent=2) + "\n")
    write_tokenizer_files(tok, out / "vlm")

    processor = make_processor(tok)
    record_case(
        vlm,
        processor,
        tok,
        make_image(112, 112),
        "put the carrot on the plate",
        OUT / "case_nora15",
        f"model_nora15 (bf16, VLM under vlm.); 112x112 image; action tokens at ids {first}..{first + FAST_TOKENS - 1}",
    )
    expert = sum(1 for k in state if not k.startswith("vlm."))
    print(f"vocab {tok.get_vocab_size()} (model {vocab_size}); {expert} tensors outside the VLM; written to {out}")


if __name__ == "__main__":
    main()
