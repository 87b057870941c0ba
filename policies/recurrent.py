"""Recurrent state: 16 tokens carried across decisions, updated by a gated (GRU) cell from the new frames.

At each decision the history stream's samples (steps ``j % s == 0``) written since the previous
decision and the current frame (at most ``max_new_frames``; 16 tokens per frame, one per cell of a 4x4 grid, from the
frame encoder of :mod:`policies.compression`, plus the frames' ages) update the state, one token
per cell, through a GRU cell shared by the cells (:class:`RecurrentCell`). Nothing else of the past
is kept.

Training: truncated backpropagation through time over 4 decisions. :func:`tbptt_segments` unrolls a
sequence of decisions and detaches the state between segments of ``window`` decisions, so gradients
flow within a segment and are cut across segments; the optimizer may step between segments. Weights
start from a fixed seed (deterministic); ``checkpoint=`` loads a trained ``state_dict``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, Sequence

import numpy as np
import torch
from memarena.policies.learned import TOKENS_PER_FRAME, FrameEncoder, LearnedMemory, downsample, frame_tokens, to_tensor
from torch import nn

from memarena.episode import Frame
from memarena.errors import UsageError
from memarena.memory import StateContext
from memarena.window import is_sample


class RecurrentCell(nn.Module):
    """``state (B, 16, d), frames (B, M, 3, 64, 64), ages (B, M) -> new state (B, 16, d)``.

    One state token per cell of the frame grid, all updated by one shared GRU cell from that cell's
    tokens of the new frames (their mean over the ``M`` frames, ages embedded, layer-normed). The
    gate decides per cell what to overwrite. A transformer layer over the state and the new frames'
    tokens together starts as a near-uniform mix in which a cue a few pixels wide does not survive
    one update: at initialisation a ridge probe read RememberColor3 at chance (33%) from such a
    state right after the cue, and at 92% from this one.
    """

    def __init__(self, dim: int = 64, n_state: int = 16):
        super().__init__()
        if n_state != TOKENS_PER_FRAME:
            raise UsageError(f"recurrent memory: n_state must be {TOKENS_PER_FRAME} (one token per cell of the frame grid), got {n_state}")
        self.dim, self.n_state = dim, n_state
        self.encoder = FrameEncoder(dim)
        self.init_state = nn.Parameter(torch.randn(n_state, dim) * 0.02)
        self.norm_in = nn.LayerNorm(dim)
        self.gru = nn.GRUCell(dim, dim)

    def initial(self, batch: int = 1) -> torch.Tensor:
        return self.init_state.expand(batch, -1, -1)

    def forward(self, state: torch.Tensor, frames: torch.Tensor, ages_s: torch.Tensor,
                mask: torch.Tensor | None = None) -> torch.Tensor:
        b, m = frames.shape[:2]
        if m == 0:
            return state
        return self.update(state, frame_tokens(self.encoder, frames, ages_s, self.dim).reshape(b, m, self.n_state, self.dim), mask)

    def update(self, state: torch.Tensor, tokens: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """One update from already encoded frames: ``tokens (B, M, 16, d)`` (features plus age
        embedding, as :func:`frame_tokens` makes them), ``mask (B, M)`` (False: padding)."""
        b, m = tokens.shape[:2]
        if m == 0:
            return state
        w = torch.ones(b, m) if mask is None else mask.float()
        x = (tokens * w[:, :, None, None]).sum(1) / w.sum(1).clamp(min=1.0)[:, None, None]
        h = self.gru(self.norm_in(x).reshape(b * self.n_state, self.dim), state.reshape(b * self.n_state, self.dim))
        return h.reshape(b, self.n_state, self.dim)


def tbptt_segments(cell: RecurrentCell, decisions: Sequence[tuple[torch.Tensor, ...]], window: int = 4,
                   state: torch.Tensor | None = None, step=None) -> Iterator[list[torch.Tensor]]:
    """Unrolls ``cell`` over ``decisions``, yielding the states of each run of ``window`` decisions.

    A decision is the inputs of one update, ``step(state, *decision)``: by default ``cell`` itself
    with ``(frames, ages)``; ``step=cell.update`` takes ``(tokens, mask)``. The state entering every
    segment is detached from the previous one, so a loss on a segment's states back-propagates
    through its own ``window`` decisions only. Lazy: the caller may ``loss.backward();
    optimizer.step()`` between segments (standard truncated BPTT).
    """
    if window < 1:
        raise ValueError("window must be >= 1")
    step = cell if step is None else step
    s = cell.initial(decisions[0][0].shape[0] if decisions else 1) if state is None else state
    for start in range(0, len(decisions), window):
        s = s.detach()
        states = []
        for inputs in decisions[start : start + window]:
            s = step(s, *inputs)
            states.append(s)
        yield states


class RecurrentMemory(LearnedMemory):
    """Recurrent state: a ``(n_state, dim)`` = (16, 64) state updated from the new frames at every decision."""

    name = "recurrent"
    reads_privileged = False
    stateful = True  # each read advances the state: replays read it at decisions only
    context_kind = "state"

    def __init__(self, dim: int = 64, n_state: int = 16, max_new_frames: int = 16, seed: int = 0,
                 checkpoint: str | None = None, module: RecurrentCell | None = None):
        if max_new_frames < 1:
            raise UsageError(f"recurrent memory: max_new_frames must be >= 1, got {max_new_frames}")
        self.max_new_frames = int(max_new_frames)
        self._init_module(module, lambda: RecurrentCell(dim, n_state), seed, checkpoint)
        self._state: torch.Tensor | None = None
        self._pending: deque = deque()

    def _clear(self) -> None:
        with torch.no_grad():
            self._state = self.module.initial(1).clone()
        # samples since the last decision that can still be picked (the newest may be the decision's own)
        self._pending = deque(maxlen=self.max_new_frames)

    def history_demand(self, step: int, decision: bool) -> bool:
        """Keeps the stream's samples until the next decision; reads the current frame at a decision."""
        return decision or is_sample(step, self.cfg.stride)

    def write(self, frame: Frame) -> None:
        if frame.step % self.cfg.stride:
            return
        if self._pending and self._pending[-1][0] == frame.step:
            self._pending.pop()  # a later frame of the same step replaces it
        self._pending.append((frame.step, frame.t, downsample(frame.history_image)))

    def new_frames(self, now: Frame) -> list[tuple[int, float, np.ndarray]]:
        """Pending samples before ``now`` (oldest first, at most ``max_new_frames - 1``), the current frame last."""
        picked = [p for p in self._pending if p[0] < now.step]
        picked = picked[-(self.max_new_frames - 1):] if self.max_new_frames > 1 else []
        return picked + [(now.step, now.t, downsample(now.history_image))]

    @torch.no_grad()
    def read(self, now: Frame) -> StateContext:
        new = self.new_frames(now)
        frames = to_tensor([p[2] for p in new])[None]
        ages = torch.tensor([now.t - p[1] for p in new], dtype=torch.float32)[None]
        self._state = self.module(self._state, frames, ages)
        self._pending.clear()
        return self.context(StateContext, now, state=self._state[0].numpy().astype(np.float32).copy())

    def nbytes(self) -> int:
        state = 0 if self._state is None else self._state.numel() * self._state.element_size()
        return int(state + sum(p[2].nbytes for p in self._pending))
