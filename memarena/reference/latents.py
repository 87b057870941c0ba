"""Memory queries: for each task, the latent the correct decision depends on.

A :class:`LatentSpec` names one latent per task and says how to read its true value from
``frame.privileged`` at decision time and what type it has:

* ``categorical`` with ``n`` classes (an index in ``[0, n)``; ``classes`` of a family share one
  label space, e.g. the nine RememberColor colours, so RememberColor3/5/9 share one head whose
  logits are restricted to the task's first ``n``);
* ``count`` (a non-negative integer, trained as a class in ``[0, n)``);
* ``continuous`` with ``dim`` values (regressed; ``scale`` is the spread used to normalise it and
  ``tolerance`` the error, in the latent's units, under which a read counts as correct);
* ``sequence`` of ``length`` classes out of ``n`` (ordered: a read is correct when every position is);
* ``set`` of ``length`` distinct classes out of ``n`` (order free: a read is correct when the sets are
  equal; the value is sorted).

MIKASA (``mikasa``, ``mikasa-vla``), from ``mikasa_robo_suite/vla/memory_envs``:

* RememberColor3/5/9 and their ``-Long`` ids: ``oracle_info`` = ``true_color_indices``, the cue's
  colour index (categorical, 3/5/9 classes out of the 9 of ``COLOR_MAPPING``);
* SeqOfColorsL (``-Long`` too): ``oracle_info`` = the ``L`` colours shown one after another, in order
  (sequence of ``L`` out of 9; success needs the touches in that order);
* BunchOfColorsL (``-Long`` too): ``oracle_info`` = the ``L`` colours shown together (a set of ``L``
  out of 9: capacity, not order);
* ShellGame*: ``oracle_info`` = the index of the cup hiding the ball (categorical, 3);
* Intercept*: ``oracle_info`` = the ball's initial velocity (x, y) in m/s (continuous, dim 2; z is 0).

The keys of ``privileged`` that reveal a task's latent are listed in :data:`ANSWER_KEYS`; the
reference actor keeps them away from its executor (:mod:`memarena.policies.actors.reference`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from memarena.cards.mikasa_late import base_task
from memarena.errors import UsageError
from memarena.registry import SUITES


@dataclass(frozen=True)
class LatentSpec:
    """One task's memory query."""

    task: str
    name: str
    kind: str  # "categorical" | "count" | "continuous"
    n: int = 0  # classes of this task (categorical, count) or of each element (sequence, set)
    length: int = 0  # elements (sequence, set)
    head: str = ""  # the shared label space / output head (e.g. "colour9", "velocity2")
    head_size: int = 0  # classes of the head (>= n) or dim (continuous)
    dim: int = 0  # continuous
    mean: tuple[float, ...] = ()  # continuous: centre of the range (normalisation)
    scale: tuple[float, ...] = ()  # continuous: half-width of the range (normalisation)
    tolerance: float = 0.0  # continuous: an L2 error (latent units) under which a read is "correct"
    source: str = "oracle_info"

    @property
    def chance(self) -> float:
        """Accuracy of a uniform guess: 1/n (categorical), one ordered pick of ``length`` distinct classes
        (sequence), one subset (set); for continuous, the chance a mean guess is within tolerance is
        reported empirically."""
        if self.kind in ("categorical", "count") and self.n:
            return 1.0 / self.n
        if self.kind == "sequence":
            return 1.0 / math.perm(self.n, self.length)
        if self.kind == "set":
            return 1.0 / math.comb(self.n, self.length)
        return float("nan")

    def value(self, privileged: Mapping[str, Any]) -> np.ndarray:
        """The true latent from a privileged mapping: () int64 for classes, (dim,) float32 for continuous."""
        if self.source not in privileged:
            raise UsageError(f"privileged state has no {self.source!r}; the latent of {self.task} needs it")
        raw = np.asarray(privileged[self.source]).reshape(-1)
        if self.kind == "continuous":
            return raw[: self.dim].astype(np.float32)
        if self.kind == "sequence":
            return raw[: self.length].astype(np.int64)
        if self.kind == "set":
            return np.sort(raw[: self.length].astype(np.int64))
        return np.asarray(int(raw[0]), np.int64)

    def normalise(self, v: np.ndarray) -> np.ndarray:
        return (np.asarray(v, np.float32) - np.asarray(self.mean, np.float32)) / np.asarray(self.scale, np.float32)

    def denormalise(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(z, np.float32) * np.asarray(self.scale, np.float32) + np.asarray(self.mean, np.float32)

    def decode(self, out: np.ndarray, n: int | None = None) -> np.ndarray:
        """The latent a head's output ``out`` (one item's vector) reads: the best of the first ``n``
        classes (categorical, count; default ``self.n``), the value in the latent's units
        (continuous), the best class per position (sequence: ``(length, n)`` logits), the ``length``
        most likely classes, sorted (set: one logit per class)."""
        out = np.asarray(out, np.float32).reshape(-1)
        if self.kind == "continuous":
            return self.denormalise(out)
        if self.kind == "sequence":
            return np.argmax(out.reshape(self.length, self.n), axis=1).astype(np.int64)
        if self.kind == "set":
            return np.sort(np.argsort(-out[: self.n], kind="stable")[: self.length]).astype(np.int64)
        k = n or self.n
        return np.asarray(int(np.argmax(out[:k] if k else out)), np.int64)

    def margin(self, out: np.ndarray, n: int | None = None) -> float:
        """How far the answer :meth:`decode` reads from ``out`` leads the nearest other answer: the
        gap between the best and the second-best class (the least such gap over a sequence's
        positions; for a set, between its last member and the best class left out); ``inf`` where
        there is no other answer, 0 for a continuous latent (its answer is ``out`` itself)."""
        out = np.asarray(out, np.float32).reshape(-1)
        if self.kind == "continuous":
            return 0.0
        if self.kind == "sequence":
            ranked = np.sort(out.reshape(self.length, self.n), axis=1)
            return float((ranked[:, -1] - ranked[:, -2]).min()) if self.n > 1 else float("inf")
        if self.kind == "set":
            ranked = np.sort(out[: self.n])[::-1]
            return float(ranked[self.length - 1] - ranked[self.length]) if self.n > self.length else float("inf")
        k = n or self.n
        ranked = np.sort(out[:k] if k else out)
        return float(ranked[-1] - ranked[-2]) if ranked.size > 1 else float("inf")

    def correct(self, pred: np.ndarray, true: np.ndarray) -> bool:
        if self.kind == "continuous":
            return float(np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(true, np.float64))) <= self.tolerance
        if self.kind == "sequence":
            return np.array_equal(np.asarray(pred).reshape(-1), np.asarray(true).reshape(-1))
        if self.kind == "set":
            return np.array_equal(np.sort(np.asarray(pred).reshape(-1)), np.sort(np.asarray(true).reshape(-1)))
        return int(np.asarray(pred).reshape(-1)[0]) == int(np.asarray(true).reshape(-1)[0])

    def as_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)


# Keys of ``frame.privileged`` (and of its ``state`` mapping) that reveal the latent, per family.
# ``actors`` / ``velocities`` are scene state; the executor gets only the members it needs (a whitelist,
# see the reference actor), so the cue cube's pose during the cue phase never reaches it either.
ANSWER_KEYS: dict[str, tuple[str, ...]] = {
    "touch": ("oracle_info", "task_cue", "state.obj_to_goal_pos", "state.masks"),
    "intercept": ("oracle_info", "task_cue", "velocities.ball"),
    "shell": ("oracle_info", "task_cue"),
    "colors": ("oracle_info", "task_cue", "state.obj_to_goal_pos", "state.next_target_mask", "state.button_pressable"),
}

_COLOURS = 9
# InterceptSlow/Medium/Fast: vx ~ U(0, 0.05), vy ~ U(VELOCITY_RANGE) (intercept_vla.py)
_VY = {"InterceptSlow": (0.25, 0.5), "InterceptMedium": (0.5, 0.75), "InterceptFast": (0.75, 1.0)}


def covers(trained: Sequence[str], task: str) -> bool:
    """Whether a reader trained on the tasks ``trained`` reads ``task``: one of them, or a
    ``mikasa-late`` task whose base task is one of them (the same env, memory query and memory
    configuration; the lead puts the cue later than any the reader saw in training, which every
    interface's reader meets alike)."""
    return task in trained or base_task(task) in trained


def latent_for(task: str) -> LatentSpec:
    """The memory query of a MIKASA task id, or of its ``mikasa-late`` variant ``late/<MIKASA id>``
    (the same query); raises ``UsageError`` for tasks without one."""
    spec = _latent_for(base_task(task))
    return spec if spec.task == task else replace(spec, task=task)


def _latent_for(task: str) -> LatentSpec:
    m = re.match(r"^RememberColor(\d+)(-Long)?-VLA-v0$", task)
    if m:
        n = int(m.group(1))
        return LatentSpec(task, "cue_colour", "categorical", n=n, head="colour9", head_size=_COLOURS)
    m = re.match(r"^(SeqOf|BunchOf)Colors(\d+)(-Long)?-VLA-v0$", task)
    if m:  # the shown colours are drawn without replacement from all 9, whatever L
        length = int(m.group(2))
        kind, name = ("sequence", "colour_order") if m.group(1) == "SeqOf" else ("set", "colour_set")
        return LatentSpec(task, name, kind, n=_COLOURS, length=length, head=f"colour9-{kind}{length}",
                          head_size=_COLOURS * length if kind == "sequence" else _COLOURS)
    if task.startswith("ShellGame") and "Shuffle" not in task and "ColorLamp" not in task:
        return LatentSpec(task, "ball_cup", "categorical", n=3, head="cup3", head_size=3)
    for fam, (lo, hi) in _VY.items():
        if task.startswith(fam + "-VLA"):
            return LatentSpec(task, "ball_initial_velocity", "continuous", head="velocity2", head_size=2, dim=2,
                              mean=(0.025, (lo + hi) / 2), scale=(0.025, (hi - lo) / 2), tolerance=0.03)
    raise UsageError(f"no memory query is declared for {task!r}; declared: RememberColor3/5/9(-Long)-VLA-v0, "
                     "SeqOfColors3/5/7(-Long)-VLA-v0, BunchOfColors3/5/7(-Long)-VLA-v0, "
                     "ShellGameTouch/Push/Pick-VLA-v0, InterceptSlow/Medium/Fast-VLA-v0")


def has_latent(task: str) -> bool:
    try:
        latent_for(task)
        return True
    except UsageError:
        return False


def family_of(task: str) -> str:
    task = base_task(task)
    if task.startswith("RememberColor"):
        return "touch"
    if task.startswith("Intercept"):
        return "intercept"
    if task.startswith("ShellGame"):
        return "shell"
    if task.startswith(("SeqOfColors", "BunchOfColors")):
        return "colors"
    raise UsageError(f"no latent family for {task!r}")


def heads_for(tasks: list[str]) -> dict[str, dict[str, Any]]:
    """Output heads a reader needs for ``tasks``: head name -> {kind, size, length (positions of a
    sequence, else 0), space (the classes it reads: the head name before its first "-", so
    RememberColor's ``colour9`` and SeqOfColors' ``colour9-sequence3`` read the same nine colours)}."""
    heads: dict[str, dict[str, Any]] = {}
    for t in tasks:
        s = latent_for(t)
        heads[s.head] = {"kind": s.kind, "size": s.head_size, "length": s.length if s.kind == "sequence" else 0,
                         "space": s.head.split("-")[0]}
    return heads


def runnable_tasks(suite_name: str) -> list[str]:
    """Tasks of a suite that have a memory query (and so a reference actor)."""
    return [t.name for t in SUITES.get(suite_name).card.tasks if has_latent(t.name)]
