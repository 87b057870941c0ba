"""What every built-in memory interface shares: :class:`MemoryBase`.

A memory keeps the instruction and the :class:`~memarena.suites.MemoryConfig` that ``reset`` hands
it, refuses to be used before ``reset`` (a clear ``RuntimeError`` instead of a ``None`` deep inside),
and builds its context with the fields every context carries (current cameras, proprio,
instruction) and the token estimate of :func:`memarena.prompt.estimate_tokens`. Subclasses clear
their stores in ``_clear`` and build their own fields in ``read``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, TypeVar

from memarena.episode import Frame
from memarena.memory import MemoryContext
from memarena.prompt import estimate_tokens
from memarena.suites import MemoryConfig

C = TypeVar("C", bound=MemoryContext)


def with_token_estimate(ctx: C, config: MemoryConfig | None, resolution: Any = "production") -> C:
    """Returns ``ctx`` with ``token_estimate`` set by :func:`memarena.prompt.estimate_tokens`."""
    return replace(ctx, token_estimate=estimate_tokens(ctx, config, resolution))


class MemoryBase:
    """Base of the built-in memories: reset bookkeeping, the read-before-reset guard, context building.

    ``resolution`` is the image resolution the token estimate assumes (``"production"``,
    ``"native"`` or ``(H, W)``).
    """

    name = ""
    reads_privileged = False
    # a read that changes the memory (the recurrent state advances): replays of recorded episodes must
    # read it on the run's decision schedule, not at every step (memarena.reference.train.read_frames)
    stateful = False
    context_kind = ""
    resolution: Any = "production"

    def __init__(self) -> None:
        self.config: MemoryConfig | None = None
        self.instruction = ""

    def reset(self, instruction: str, config: MemoryConfig) -> None:
        self.instruction, self.config = instruction, config
        self._clear()

    def _clear(self) -> None:
        """Forgets the last episode (called by ``reset``, after ``config`` is set)."""

    @property
    def cfg(self) -> MemoryConfig:
        """The configuration of the current episode; using a memory before ``reset`` is a bug."""
        if self.config is None:
            raise RuntimeError(f"{type(self).__name__}.read before reset")
        return self.config

    def context(self, kind: type[C], now: Frame, **fields: Any) -> C:
        """A ``kind`` context for the decision at ``now`` with the token estimate filled in."""
        ctx = kind(current=dict(now.current_images), proprio=now.proprio, instruction=self.instruction, **fields)
        return with_token_estimate(ctx, self.cfg, self.resolution)
