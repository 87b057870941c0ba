"""Prompt builder Phi (paper, Eq. 2) and the per-decision token estimate.

:func:`build_messages` renders a context as a chat message list in the Qwen3-VL video convention:
a system turn describing the embodiment, the camera layout and the timestamp convention; then a
user turn holding, for every temporal patch of the history video, its plaintext timestamp
(``"<12.5 seconds>"``) followed by the patch's frames; then the current cameras as images (no
timestamps: single-frame cameras are images, multi-frame cameras are video); then the instruction.

:func:`estimate_tokens` counts what that prompt costs a Qwen3-VL-style backbone (16x16 patches,
2x2 spatial merge, temporal patch 2)::

    tokens = SCAFFOLD + text(system + instruction)
           + sum over temporal patches p   [ ts(p) + 2 + v(H_v, W_v) ]
           + sum over current images i     [ 2 + v(H_i, W_i) ]

    v(H, W) = (H / 32) * (W / 32)          vision tokens of one image or one temporal patch
    ts(p)   = len(f"{tau_p:.1f}") + 3      "<", one token per digit and ".", " seconds", ">"
    text(x) = ceil(len(x) / 4)             about four characters per token of English
    SCAFFOLD = 13                          <|im_start|>/<|im_end|> role markers of three turns

``2`` is the ``<|vision_start|>``/``<|vision_end|>`` pair. Frames are counted at the production
resolution 256x320 (``v = 80``): the paper's SWA appendix sizes one temporal patch unit as "its
plaintext timestamp (6-8 tokens), the vision delimiters and 80 video tokens, 88-90 tokens in all",
and its runtime keeps every frame at the production resolution. Calibration (``tests/test_memory.py``
pins it): a 60 s window at 2 fps (RMBench, 120 frames, 60 patches) with two wrist images comes to
about 5.6k tokens, the paper's figure ("a 60 s history occupies roughly 5.6k tokens").
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from memarena.memory import FrameSetContext, MemoryContext, StateContext, SymbolicContext, TokenContext, VideoContext
from memarena.suites import MemoryConfig
from memarena.window import patch_timestamps, temporal_patches

PATCH = 16
MERGE = 2
TEMPORAL_PATCH = 2
PRODUCTION_RESOLUTION = (256, 320)  # (H, W): 8 x 10 merged patches = 80 tokens per image / patch
SCAFFOLD_TOKENS = 13
VISION_DELIMITERS = 2

Resolution = tuple[int, int] | str | None


def vision_tokens(height: int, width: int) -> int:
    """Tokens of one image (or one temporal patch of video) after resizing to multiples of 32."""
    unit = PATCH * MERGE
    return max(1, round(height / unit)) * max(1, round(width / unit))


def timestamp_text(seconds: float) -> str:
    """Qwen3-VL's plaintext timestamp of a temporal patch."""
    return f"<{seconds:.1f} seconds>"


def timestamp_tokens(seconds: float) -> int:
    """Tokens of :func:`timestamp_text`: digits and "." one each, plus "<", " seconds", ">"."""
    return len(f"{seconds:.1f}") + 3


def text_tokens(text: str) -> int:
    return math.ceil(len(text) / 4)


def _hw(resolution: Resolution, image: np.ndarray | None) -> tuple[int, int]:
    if resolution in (None, "native") and image is not None:
        return int(image.shape[-3]), int(image.shape[-2])
    if resolution in (None, "native", "production"):
        return PRODUCTION_RESOLUTION
    h, w = resolution  # type: ignore[misc]
    return int(h), int(w)


def describe(config: MemoryConfig | None, context: MemoryContext) -> str:
    """The system text: embodiment, camera layout and the timestamp convention in use."""
    parts = []
    if config is not None:
        if config.embodiment:
            parts.append(f"Robot: {config.embodiment}.")
        cams = ", ".join(config.current_cameras) or "none"
        if isinstance(context, VideoContext):
            parts.append(
                f"Cameras: a video from the {config.history_camera} camera covering up to the last "
                f"{config.window_s:g} s at {config.video_fps:g} frames per second, ending at the current frame; "
                f"current images from: {cams}."
            )
        elif isinstance(context, FrameSetContext):
            parts.append(
                f"Cameras: {'ordered' if context.ordered else 'unordered'} frames retrieved from the "
                f"{config.history_camera} camera's history; current images from: {cams}."
            )
        else:
            parts.append(f"Cameras: current images from: {cams}.")
    if isinstance(context, VideoContext):
        if context.timestamp_mode == "absolute":
            parts.append("Timestamps: seconds since the start of the episode.")
        else:
            parts.append("Timestamps: seconds since the first frame of the video; the last frame is now.")
    parts.append("Describe the current sub-task in one sentence.")
    return " ".join(parts)


def _symbolic_text(ctx: SymbolicContext) -> str:
    def plain(v: Any) -> Any:
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, Mapping):
            return {str(k): plain(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [plain(x) for x in v]
        return v

    return json.dumps({"objects": plain(ctx.objects), "events": plain(ctx.events)}, separators=(",", ":"), default=str)


def build_messages(context: MemoryContext, config: MemoryConfig | None = None) -> list[dict[str, Any]]:
    """Chat messages (Qwen-VL content-list style) for one decision.

    Content items: ``{"type": "text", "text": ...}``, ``{"type": "video", "video": (2, H, W, 3)
    uint8, "timestamp_s": tau}`` (one temporal patch, preceded by its timestamp text unless the
    context is a frame set), ``{"type": "image", "image": (H, W, 3) uint8, "camera": name}``.
    Token and state contexts carry no pixels; they appear as ``{"type": "memory_tokens", "tokens":
    (N, D)}`` items for a backbone with a matching input projection.
    """
    content: list[dict[str, Any]] = []
    if isinstance(context, VideoContext) and len(context.frames):
        taus = patch_timestamps(context.timestamps_s, TEMPORAL_PATCH)
        for group, tau in zip(temporal_patches(len(context.frames), TEMPORAL_PATCH), taus, strict=True):
            content.append({"type": "text", "text": timestamp_text(float(tau))})
            content.append({"type": "video", "video": context.frames[list(group)], "timestamp_s": float(tau)})
    elif isinstance(context, FrameSetContext):
        for frame in context.frames:
            content.append({"type": "image", "image": frame, "camera": config.history_camera if config else "history"})
    elif isinstance(context, TokenContext | StateContext):
        tokens = context.tokens if isinstance(context, TokenContext) else context.state
        content.append({"type": "memory_tokens", "tokens": tokens})
    elif isinstance(context, SymbolicContext):
        content.append({"type": "text", "text": "Memory: " + _symbolic_text(context)})
    for cam, image in context.current.items():
        content.append({"type": "image", "image": image, "camera": cam})
    content.append({"type": "text", "text": context.instruction})
    return [
        {"role": "system", "content": [{"type": "text", "text": describe(config, context)}]},
        {"role": "user", "content": content},
    ]


def estimate_tokens(context: MemoryContext, config: MemoryConfig | None = None, resolution: Resolution = "production") -> int:
    """Backbone tokens of :func:`build_messages` for ``context`` (formula in the module docstring).

    ``resolution``: ``"production"`` (256x320, the default), ``"native"`` (the arrays' own sizes),
    or an explicit ``(H, W)``.
    """
    messages = build_messages(context, config)
    total = SCAFFOLD_TOKENS
    for message in messages:
        for item in message["content"]:
            kind = item["type"]
            if kind == "text":
                text = item["text"]
                # timestamps follow the digit-per-token rule; other text the 4-characters rule
                if text.startswith("<") and text.endswith(" seconds>"):
                    total += timestamp_tokens(float(text[1:-9]))
                else:
                    total += text_tokens(text)
            elif kind == "video":
                total += VISION_DELIMITERS + vision_tokens(*_hw(resolution, item["video"][0]))
            elif kind == "image":
                total += VISION_DELIMITERS + vision_tokens(*_hw(resolution, item["image"]))
            elif kind == "memory_tokens":
                tokens = item["tokens"]
                total += VISION_DELIMITERS + (0 if tokens is None else int(np.shape(tokens)[0]))
    return int(total)


def render_text(messages: list[dict[str, Any]]) -> str:
    """The messages as one plain string with ``<video>``/``<image>`` placeholders (for logs and tests)."""
    lines = []
    for message in messages:
        parts = []
        for item in message["content"]:
            kind = item["type"]
            if kind == "text":
                parts.append(item["text"])
            elif kind == "video":
                parts.append(f"<video:{len(item['video'])}>")
            elif kind == "image":
                parts.append(f"<image:{item.get('camera', '')}>")
            else:
                parts.append(f"<memory:{np.shape(item['tokens'])[0] if item['tokens'] is not None else 0}>")
        lines.append(f"{message['role']}: " + " ".join(parts))
    return "\n".join(lines)
