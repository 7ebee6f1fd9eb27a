#!/usr/bin/env python3
"""Reference fixtures for the Rust Qwen2.5-VL backbone (crates/backbone/src/qwen2_5_vl).

Builds a tiny Qwen2.5-VL (random weights, fixed seed), a small byte-level BPE
tokenizer with Qwen's special tokens, and records what the Hugging Face
reference implementation computes for a fixed generated image and prompt:
pixel values after preprocessing, image_grid_thw, the chat-templated
input ids, the vision tower (merger) output, the hidden states (embeddings,
after layer 1 and the last, normed), the logits, and 16 greedily generated
tokens with repetition penalty 1.0 and 1.05 (Embodied-R1's value).

Two models and two cases are written under
crates/backbone/tests/fixtures/qwen2_5_vl/:

* model_sharded/: f32 weights as transformers 5.x saves them
  (`model.visual.*`, `model.language_model.*`), split into two shards with
  `model.safetensors.index.json`, and the 5.x `config.json` (text_config,
  rope_parameters).
* model_single/: the same weights rounded to bf16 in one `model.safetensors`
  with the names and the flat `config.json` of the original Qwen2.5-VL
  checkpoints (`visual.*`, `model.*`, `rope_scaling`), which is how
  Embodied-R1-3B ships (transformers 4.51).
* case_small/ (model_sharded): a 40x30 image; smart resize scales it UP
  (min_pixels branch) to 84x56, one attention window.
* case_large/ (model_single): a 300x200 image; smart resize scales it DOWN
  (max_pixels branch) to 252x168, 6 attention windows of the vision tower.

Image preprocessing is the slow PIL path (`Qwen2VLImageProcessorPil`, PIL
bicubic on uint8), which is what transformers 4.51 (Embodied-R1's pin) uses
by default; the torchvision path of 5.x resizes differently. Attention is
the eager implementation, everything in float32 on the CPU.

Run (made with Python 3.11, torch 2.15.0, transformers 5.27.1,
tokenizers 0.23.3, pillow 13.0.0, numpy 2.4.6, safetensors 0.8.0,
torchvision 0.29.2 (only for the processor's unused video part)):

    python -m venv /tmp/qwenpy
    /tmp/qwenpy/bin/pip install torch torchvision transformers tokenizers safetensors pillow numpy
    /tmp/qwenpy/bin/python tools/qwen_fixture/make_fixture.py

The output is deterministic for a given set of versions (seeded weights,
generated images, a tokenizer trained on a fixed corpus).
"""

import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw
from safetensors.torch import save_file
from tokenizers import Regex, Tokenizer, decoders, models, normalizers, pre_tokenizers, trainers

import transformers
from transformers import (
    PreTrainedTokenizerFast,
    Qwen2_5_VLConfig,
    Qwen2_5_VLForConditionalGeneration,
    Qwen2_5_VLProcessor,
)
from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil
from transformers.models.qwen2_vl.video_processing_qwen2_vl import Qwen2VLVideoProcessor

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "crates/backbone/tests/fixtures/qwen2_5_vl"
SEED = 20261213

# Qwen2.5-VL's special tokens, in Qwen's order (appended after the BPE vocabulary).
SPECIAL = [
    "<|endoftext|>",
    "<|im_start|>",
    "<|im_end|>",
    "<|object_ref_start|>",
    "<|object_ref_end|>",
    "<|box_start|>",
    "<|box_end|>",
    "<|quad_start|>",
    "<|quad_end|>",
    "<|vision_start|>",
    "<|vision_end|>",
    "<|vision_pad|>",
    "<|image_pad|>",
    "<|video_pad|>",
]

# Qwen2's pre-tokenizer split (as in Qwen2.5-VL's tokenizer.json).
QWEN_SPLIT = (
    r"(?i:'s|'t|'re|'ve|'m|'ll|'d)|[^\r\n\p{L}\p{N}]?\p{L}+|\p{N}| ?[^\s\p{L}\p{N}]+[\r\n]*|\s*[\r\n]+|\s+(?!\S)|\s+"
)

# Qwen2.5-VL-Instruct's chat template (chat_template.json of the HF checkpoints).
CHAT_TEMPLATE = (
    "{% set image_count = namespace(value=0) %}{% set video_count = namespace(value=0) %}"
    "{% for message in messages %}{% if loop.first and message['role'] != 'system' %}"
    "<|im_start|>system\nYou are a helpful assistant.<|im_end|>\n{% endif %}"
    "<|im_start|>{{ message['role'] }}\n{% if message['content'] is string %}"
    "{{ message['content'] }}<|im_end|>\n{% else %}{% for content in message['content'] %}"
    "{% if content['type'] == 'image' or 'image' in content or 'image_url' in content %}"
    "{% set image_count.value = image_count.value + 1 %}{% if add_vision_id %}Picture {{ image_count.value }}: {% endif %}"
    "<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif content['type'] == 'video' or 'video' in content %}"
    "{% set video_count.value = video_count.value + 1 %}{% if add_vision_id %}Video {{ video_count.value }}: {% endif %}"
    "<|vision_start|><|video_pad|><|vision_end|>"
    "{% elif 'text' in content %}{{ content['text'] }}{% endif %}{% endfor %}<|im_end|>\n{% endif %}{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)

SUFFIX = (
    "You FIRST think about the reasoning process as an internal monologue and then provide the final answer. "
    "The reasoning process and answer are enclosed within <think> </think> and <answer> </answer> tags. "
    "The answer consists only of several coordinate points, with the overall format being: "
    "<think> reasoning process here </think><answer><point>[[x1, y1], [x2, y2], ...]</point></answer>"
)
RRG = (
    "You are currently a robot performing robotic manipulation tasks. The task instruction is: {instruction}. "
    "Use 2D points to mark the target location where the object you need to manipulate in the task should "
    "ultimately be moved. "
)
REG = (
    "Provide one or more points coordinate of objects region {instruction}. The results are presented in a format "
    "<point>[[x1,y1], [x2,y2], ...]</point>. "
)

CORPUS = [
    RRG.format(instruction="put carrot on plate") + SUFFIX,
    REG.format(instruction="the spoon next to the towel") + SUFFIX,
    "put the spoon on the towel. stack the green block on the yellow block. put eggplant into yellow basket.",
    "<think> The carrot is on the left, the plate is on the right. </think><answer><point>[[120, 84], [131, 90]]</point></answer>",
    "You are a helpful assistant. system user assistant 0123456789 [[, ]] Picture Video",
]

MIN_PIXELS = 28 * 28 * 4
MAX_PIXELS = 28 * 28 * 64


def build_tokenizer() -> Tokenizer:
    tok = Tokenizer(models.BPE())
    tok.normalizer = normalizers.NFC()
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [
            pre_tokenizers.Split(Regex(QWEN_SPLIT), behavior="isolated", invert=False),
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False, trim_offsets=False),
        ]
    )
    tok.decoder = decoders.ByteLevel(add_prefix_space=False, use_regex=False, trim_offsets=False)
    trainer = trainers.BpeTrainer(
        vocab_size=420,
        min_frequency=1,
        show_progress=False,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
    )
    tok.train_from_iterator(CORPUS * 3, trainer=trainer)
    tok.add_special_tokens(SPECIAL)
    return tok


def make_image(width: int, height: int) -> Image.Image:
    """A deterministic test picture: a colour gradient with a few shapes."""
    y, x = np.mgrid[0:height, 0:width]
    rgb = np.stack(
        [
            (255 * x / max(width - 1, 1)),
            (255 * y / max(height - 1, 1)),
            (127 + 127 * np.sin(x / 5.0) * np.cos(y / 7.0)),
        ],
        axis=-1,
    ).astype(np.uint8)
    im = Image.fromarray(rgb, "RGB")
    d = ImageDraw.Draw(im)
    d.rectangle([width // 8, height // 6, width // 3, height // 2], fill=(220, 40, 30))
    d.ellipse([width // 2, height // 3, width * 7 // 8, height * 5 // 6], fill=(20, 200, 60))
    d.line([0, height - 1, width - 1, 0], fill=(250, 250, 250), width=2)
    return im


def tiny_config(ids: dict, vocab_size: int) -> Qwen2_5_VLConfig:
    text = dict(
        vocab_size=vocab_size,
        hidden_size=64,
        intermediate_size=128,
        num_hidden_layers=2,
        num_attention_heads=4,
        num_key_value_heads=2,
        hidden_act="silu",
        max_position_embeddings=2048,
        rms_norm_eps=1e-6,
        rope_parameters={"rope_type": "default", "rope_theta": 1000000.0, "mrope_section": [2, 3, 3]},
        bos_token_id=ids["<|endoftext|>"],
        eos_token_id=ids["<|im_end|>"],
        tie_word_embeddings=True,
    )
    vision = dict(
        depth=3,
        hidden_size=32,
        hidden_act="silu",
        intermediate_size=64,
        num_heads=2,
        in_channels=3,
        patch_size=14,
        spatial_merge_size=2,
        temporal_patch_size=2,
        tokens_per_second=2,
        window_size=112,
        out_hidden_size=64,
        fullatt_block_indexes=[1],
    )
    return Qwen2_5_VLConfig(
        text_config=text,
        vision_config=vision,
        image_token_id=ids["<|image_pad|>"],
        video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
        tie_word_embeddings=True,
    )


def legacy_config(cfg: Qwen2_5_VLConfig, ids: dict) -> dict:
    """The flat config.json layout of the original Qwen2.5-VL-3B checkpoints (transformers 4.4x-4.51)."""
    t, v = cfg.text_config, cfg.vision_config
    return {
        "architectures": ["Qwen2_5_VLForConditionalGeneration"],
        "attention_dropout": 0.0,
        "bos_token_id": ids["<|endoftext|>"],
        "eos_token_id": ids["<|im_end|>"],
        "vision_start_token_id": ids["<|vision_start|>"],
        "vision_end_token_id": ids["<|vision_end|>"],
        "vision_token_id": ids["<|vision_pad|>"],
        "image_token_id": ids["<|image_pad|>"],
        "video_token_id": ids["<|video_pad|>"],
        "hidden_act": t.hidden_act,
        "hidden_size": t.hidden_size,
        "initializer_range": 0.02,
        "intermediate_size": t.intermediate_size,
        "max_position_embeddings": t.max_position_embeddings,
        "max_window_layers": 70,
        "model_type": "qwen2_5_vl",
        "num_attention_heads": t.num_attention_heads,
        "num_hidden_layers": t.num_hidden_layers,
        "num_key_value_heads": t.num_key_value_heads,
        "rms_norm_eps": t.rms_norm_eps,
        "rope_theta": t.rope_parameters["rope_theta"],
        "sliding_window": 32768,
        "tie_word_embeddings": True,
        "torch_dtype": "bfloat16",
        "transformers_version": "4.51.3",
        "use_cache": True,
        "use_sliding_window": False,
        "vision_config": {
            "depth": v.depth,
            "hidden_act": v.hidden_act,
            "hidden_size": v.hidden_size,
            "intermediate_size": v.intermediate_size,
            "num_heads": v.num_heads,
            "in_chans": v.in_channels,
            "out_hidden_size": v.out_hidden_size,
            "patch_size": v.patch_size,
            "spatial_merge_size": v.spatial_merge_size,
            "spatial_patch_size": v.patch_size,
            "window_size": v.window_size,
            "fullatt_block_indexes": list(v.fullatt_block_indexes),
            "tokens_per_second": v.tokens_per_second,
            "temporal_patch_size": v.temporal_patch_size,
        },
        "rope_scaling": {"type": "mrope", "mrope_section": list(t.rope_parameters["mrope_section"])},
        "vocab_size": t.vocab_size,
    }


def legacy_name(name: str) -> str:
    if name.startswith("model.visual."):
        return "visual." + name[len("model.visual.") :]
    if name.startswith("model.language_model."):
        return "model." + name[len("model.language_model.") :]
    return name


def save_sharded(state: dict, out: Path) -> None:
    names = sorted(state)
    half = len(names) // 2
    shards = [names[:half], names[half:]]
    weight_map = {}
    total = 0
    for i, shard in enumerate(shards, start=1):
        file = f"model-{i:05d}-of-{len(shards):05d}.safetensors"
        save_file({n: state[n].contiguous() for n in shard}, str(out / file), metadata={"format": "pt"})
        for n in shard:
            weight_map[n] = file
            total += state[n].numel() * state[n].element_size()
    index = {"metadata": {"total_size": total}, "weight_map": weight_map}
    (out / "model.safetensors.index.json").write_text(json.dumps(index, indent=2, sort_keys=True) + "\n")


def write_tokenizer_files(tok: Tokenizer, out: Path) -> None:
    tok.save(str(out / "tokenizer.json"))
    (out / "chat_template.json").write_text(json.dumps({"chat_template": CHAT_TEMPLATE}, indent=2) + "\n")
    (out / "preprocessor_config.json").write_text(
        json.dumps(
            {
                "min_pixels": MIN_PIXELS,
                "max_pixels": MAX_PIXELS,
                "patch_size": 14,
                "temporal_patch_size": 2,
                "merge_size": 2,
                "image_mean": [0.48145466, 0.4578275, 0.40821073],
                "image_std": [0.26862954, 0.26130258, 0.27577711],
                "image_processor_type": "Qwen2VLImageProcessor",
                "processor_class": "Qwen2_5_VLProcessor",
            },
            indent=2,
        )
        + "\n"
    )
    (out / "generation_config.json").write_text(
        json.dumps(
            {
                "bos_token_id": tok.token_to_id("<|endoftext|>"),
                "eos_token_id": [tok.token_to_id("<|im_end|>"), tok.token_to_id("<|endoftext|>")],
                "pad_token_id": tok.token_to_id("<|endoftext|>"),
                "do_sample": False,
                "repetition_penalty": 1.05,
            },
            indent=2,
        )
        + "\n"
    )


def record_case(model, processor, tok: Tokenizer, image: Image.Image, prompt: str, out: Path, note: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    image.save(out / "image.png")
    messages = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": prompt}]}]
    text = processor.apply_chat_template(messages, tokenize=False, add_generation_prompt=True)
    inputs = processor(text=[text], images=[Image.open(out / "image.png").convert("RGB")], return_tensors="pt")
    ids = inputs["input_ids"]
    eos = [tok.token_to_id("<|im_end|>"), tok.token_to_id("<|endoftext|>")]
    with torch.no_grad():
        vis = model.model.visual(inputs["pixel_values"], grid_thw=inputs["image_grid_thw"]).pooler_output
        fwd = model(**inputs, output_hidden_states=True)
        gens = {}
        for penalty in (1.0, 1.05):
            g = model.generate(
                **inputs,
                max_new_tokens=16,
                do_sample=False,
                repetition_penalty=penalty,
                eos_token_id=eos,
                pad_token_id=eos[1],
            )
            gens[penalty] = g[0, ids.shape[1] :].tolist()
    hs = fwd.hidden_states
    tensors = {
        "pixel_values": inputs["pixel_values"].float().contiguous(),
        "image_grid_thw": inputs["image_grid_thw"].to(torch.int64).contiguous(),
        "input_ids": ids[0].to(torch.int64).contiguous(),
        "vision_output": vis.float().contiguous(),
        "hidden_states_0": hs[0][0].float().contiguous(),
        "hidden_states_1": hs[1][0].float().contiguous(),
        "hidden_states_last": hs[-1][0].float().contiguous(),
        "logits": fwd.logits[0].float().contiguous(),
    }
    save_file(tensors, str(out / "reference.safetensors"))
    w, h = image.size
    meta = {
        "note": note,
        "image": "image.png",
        "image_size": [w, h],
        "prompt": prompt,
        "chat_text": text,
        "num_hidden_states": len(hs),
        "generated_ids_penalty_1_0": gens[1.0],
        "generated_ids_penalty_1_05": gens[1.05],
        "generated_text_penalty_1_0": tok.decode(gens[1.0], skip_special_tokens=True),
        "generated_text_penalty_1_05": tok.decode(gens[1.05], skip_special_tokens=True),
        "image_processor": "Qwen2VLImageProcessorPil (slow path: PIL bicubic on uint8, numpy rescale/normalize)",
        "attn_implementation": "eager",
        "versions": {
            "python": sys.version.split()[0],
            "torch": torch.__version__,
            "transformers": transformers.__version__,
            "tokenizers": __import__("tokenizers").__version__,
            "pillow": Image.__version__,
            "numpy": np.__version__,
        },
    }
    (out / "reference.json").write_text(json.dumps(meta, indent=2) + "\n")


def randomize(model: torch.nn.Module) -> None:
    """Random weights, with non-trivial norms and biases (init leaves those at 1 and 0)."""
    with torch.no_grad():
        for name, p in sorted(model.named_parameters()):
            if name.endswith("norm.weight") or "norm1" in name or "norm2" in name or "ln_q" in name:
                p.copy_(1.0 + 0.1 * torch.randn_like(p))
            elif name.endswith("bias"):
                p.copy_(0.05 * torch.randn_like(p))
            else:
                p.copy_(torch.randn_like(p) * (1.0 / math.sqrt(p.shape[-1] if p.dim() > 1 else 1)))


def make_processor(tok: Tokenizer) -> Qwen2_5_VLProcessor:
    hf_tok = PreTrainedTokenizerFast(
        tokenizer_object=tok, eos_token="<|im_end|>", pad_token="<|endoftext|>", extra_special_tokens={}
    )
    image_processor = Qwen2VLImageProcessorPil(min_pixels=MIN_PIXELS, max_pixels=MAX_PIXELS)
    # The video processor is unused (one still image) but the processor requires one.
    return Qwen2_5_VLProcessor(
        image_processor=image_processor,
        tokenizer=hf_tok,
        video_processor=Qwen2VLVideoProcessor(),
        chat_template=CHAT_TEMPLATE,
    )


def main() -> None:
    torch.manual_seed(SEED)
    tok = build_tokenizer()
    ids = {s: tok.token_to_id(s) for s in SPECIAL}
    vocab_size = int(math.ceil(tok.get_vocab_size() / 64.0) * 64)  # padded like Qwen's 151936

    cfg = tiny_config(ids, vocab_size)
    model = Qwen2_5_VLForConditionalGeneration._from_config(cfg, attn_implementation="eager", dtype=torch.float32)
    model.eval()
    randomize(model)
    n_params = sum(p.numel() for p in model.parameters())
    processor = make_processor(tok)

    OUT.mkdir(parents=True, exist_ok=True)

    # Model 1: transformers 5.x names and config, sharded f32.
    sharded = OUT / "model_sharded"
    sharded.mkdir(exist_ok=True)
    state = {k: v.detach().clone() for k, v in model.state_dict().items() if k != "lm_head.weight"}
    save_sharded(state, sharded)
    cfg.save_pretrained(str(sharded))
    write_tokenizer_files(tok, sharded)
    prompt_small = RRG.format(instruction="put carrot on plate") + SUFFIX
    record_case(
        model,
        processor,
        tok,
        make_image(40, 30),
        prompt_small,
        OUT / "case_small",
        "model_sharded; 40x30 image resized up to 84x56 (min_pixels branch), one vision window",
    )

    # Model 2: the same weights rounded to bf16, original (4.51) names and flat config, one file.
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(p.to(torch.bfloat16).to(torch.float32))
    single = OUT / "model_single"
    single.mkdir(exist_ok=True)
    legacy = {legacy_name(k): v.detach().to(torch.bfloat16).contiguous() for k, v in model.state_dict().items()}
    legacy.pop("lm_head.weight", None)
    save_file(legacy, str(single / "model.safetensors"), metadata={"format": "pt"})
    (single / "config.json").write_text(json.dumps(legacy_config(cfg, ids), indent=2) + "\n")
    write_tokenizer_files(tok, single)
    prompt_large = REG.format(instruction="the spoon next to the towel") + SUFFIX
    record_case(
        model,
        processor,
        tok,
        make_image(300, 200),
        prompt_large,
        OUT / "case_large",
        "model_single (bf16 weights); 300x200 image resized down to 252x168 (max_pixels branch), 6 vision windows",
    )
    print(f"{n_params} parameters; vocab {tok.get_vocab_size()} (model {vocab_size}); written to {OUT}")


if __name__ == "__main__":
    main()
