"""The memory protocol: what of the past a model may see at each decision.

A :class:`MemoryInterface` is written every control step and read at each decision. What ``read``
returns is a typed :class:`MemoryContext`; its type *is* the interface's contract with the model:
native video with timestamps, an unordered frame set, a fixed number of tokens, a recurrent state,
or a symbolic store.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from memarena.episode import Frame
from memarena.suites import MemoryConfig


@dataclass(frozen=True)
class MemoryContext:
    """Base of every context. ``current`` holds the current cameras (``C_cur``) as images.

    ``token_estimate`` is the estimated number of backbone tokens this context costs (0 where not
    meaningful); the runner logs it per decision.
    """

    kind: ClassVar[str] = "none"
    current: Mapping[str, np.ndarray] = field(default_factory=dict)
    proprio: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    instruction: str = ""
    token_estimate: int = 0


@dataclass(frozen=True)
class VideoContext(MemoryContext):
    """Native history: frames in temporal order, oldest first, the current frame last.

    Attributes:
        frames: (N, H, W, 3) uint8, N <= K.
        steps: (N,) control step of each frame.
        timestamps_s: (N,) seconds, window-relative (0 = first frame of the window) or
            episode-absolute, as ``timestamp_mode`` says.
    """

    kind: ClassVar[str] = "video"
    frames: np.ndarray = field(default_factory=lambda: np.zeros((0, 1, 1, 3), np.uint8))
    steps: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    timestamps_s: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float64))
    timestamp_mode: str = "window"


@dataclass(frozen=True)
class FrameSetContext(MemoryContext):
    """Retrieved frames, (N, H, W, 3) uint8, with no order or timestamps unless ``ordered``."""

    kind: ClassVar[str] = "frameset"
    frames: np.ndarray = field(default_factory=lambda: np.zeros((0, 1, 1, 3), np.uint8))
    ordered: bool = False


@dataclass(frozen=True)
class TokenContext(MemoryContext):
    """History compressed into a fixed number of tokens, (N_tokens, D) float32."""

    kind: ClassVar[str] = "tokens"
    tokens: Any = None


@dataclass(frozen=True)
class StateContext(MemoryContext):
    """A recurrent state carried across decisions, (N_tokens, D) float32."""

    kind: ClassVar[str] = "state"
    state: Any = None


@dataclass(frozen=True)
class SymbolicContext(MemoryContext):
    """A structured store: objects with attributes and positions, events with times (seconds)."""

    kind: ClassVar[str] = "symbolic"
    objects: tuple[Mapping[str, Any], ...] = ()
    events: tuple[Mapping[str, Any], ...] = ()


@dataclass(frozen=True)
class FramesContext(MemoryContext):
    """The raw frames written since the previous decision (oldest first), for a server-side memory
    (``--policy relay`` on the client, the server's own memory reads them)."""

    kind: ClassVar[str] = "frames"
    frames: tuple[Frame, ...] = ()


@runtime_checkable
class MemoryInterface(Protocol):
    """What every memory policy implements.

    ``reset`` must leave no trace of the previous episode; ``write`` is called for every frame the
    simulator yields (several per step where a suite returns several); ``read`` is called at each
    decision with the current frame; ``nbytes`` is the resident size in bytes, logged per episode.
    A memory that needs ground truth (``symbolic-gt``) sets ``reads_privileged = True``; every
    other memory receives frames with ``privileged`` emptied. A memory whose ``read`` changes what
    it holds (the recurrent state advances at each read) may set ``stateful = True``: training and
    probing then replay its reads on the run's decision schedule only (every ``n_e`` steps).
    """

    name: str
    reads_privileged: bool

    def reset(self, instruction: str, config: MemoryConfig) -> None: ...

    def write(self, frame: Frame) -> None: ...

    def read(self, now: Frame) -> MemoryContext: ...

    def nbytes(self) -> int: ...
