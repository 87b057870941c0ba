"""Window arithmetic of the native history (paper, Eq. 1), as pure functions of integers.

The history camera's stream is sampled at ``f_v`` on a fixed clock: the *samples* are the control
steps ``j`` with ``j % s == 0``, ``s = round(f_c / f_v)``. At a decision at control step ``t`` the
native window is the latest samples up to ``t`` and the current frame, at most ``K = T_w * f_v``
frames:

    V_t = (o_{t-(K-1)s}, ..., o_{t-s}, o_t)                       when t is a sample (Eq. 1),
    V_t = (o_{g-(K-2)s}, ..., o_{g-s}, o_g, o_t),  g = s * (t // s) otherwise,

restricted to steps ``>= 0`` (an episode younger than ``T_w`` yields a shorter clip). Where every
decision falls on a sample (``s = 1``, as for MIKASA-Robo, or decisions every multiple of ``s``)
this is Eq. 1 exactly. The clock is fixed rather than counted back from each decision because then
consecutive decisions share all but their newest frames (the paper's shared-prefix prefill needs
exactly that), every interface reads the same sampled stream, and which frames a memory keeps is
known before a step is rendered (:mod:`memarena.demand`), whenever decisions fall.

Timestamps are plaintext seconds, ``step / f_c``: window-relative (``"window"``, the deployed
default: 0 = first frame of the window) or episode-absolute (``"absolute"``, the SWA variant's
convention, immutable once emitted).

Retention. A future decision returns at most the latest ``K`` samples, so a native memory keeps the
samples of the last ``(K-1)s + 1`` steps (:func:`retention_span` steps, at most ``K`` frames); that
bound does not grow with the episode.
"""

from __future__ import annotations

import numpy as np

from memarena.suites import MemoryConfig

TIMESTAMP_MODES = ("window", "absolute")


def is_sample(step: int, stride: int) -> bool:
    """Whether control step ``step`` is a sample of the history stream (``step % s == 0``)."""
    return step >= 0 and step % stride == 0


def is_decision(step, execute_steps: int):
    """Whether control step ``step`` is a decision of a closed-loop actor on the card's schedule: one
    every ``n_e`` = ``execute_steps`` steps from step 0 (the runner's loop, where an executor acts in
    between). ``step`` may be an integer array; the answer is then elementwise."""
    return step % max(1, int(execute_steps)) == 0


def window_steps(t: int, max_frames: int, stride: int) -> np.ndarray:
    """Control steps of the window at a decision at ``t``, oldest first, ``t`` last; only steps ``>= 0``.

    >>> window_steps(20, 4, 10).tolist()
    [0, 10, 20]
    >>> window_steps(25, 4, 10).tolist()
    [0, 10, 20, 25]
    """
    if t < 0:
        raise ValueError(f"decision step must be >= 0, got {t}")
    if max_frames < 1 or stride < 1:
        raise ValueError(f"need max_frames >= 1 and stride >= 1, got K={max_frames}, s={stride}")
    g = stride * (t // stride)
    n = min(max_frames - (g != t), g // stride + 1)
    samples = g - stride * np.arange(n - 1, -1, -1, dtype=np.int64)
    return samples if g == t else np.append(samples, np.int64(t))


def config_window_steps(t: int, config: MemoryConfig) -> np.ndarray:
    """:func:`window_steps` with ``K`` and ``s`` of a suite's :class:`MemoryConfig`."""
    return window_steps(t, config.max_frames, config.stride)


def retention_span(max_frames: int, stride: int) -> int:
    """Steps whose samples a native memory must keep: ``(K-1)s + 1`` (see the module docstring)."""
    return (max_frames - 1) * stride + 1


def in_window(j: int, t: int, max_frames: int, stride: int) -> bool:
    """Whether frame ``j`` is part of the window at decision ``t``."""
    if j == t:
        return j >= 0
    g = stride * (t // stride)
    n = min(max_frames - (g != t), g // stride + 1)
    return 0 <= j <= g and j % stride == 0 and (g - j) // stride < n


def timestamps(steps: np.ndarray, control_hz: float, mode: str = "window") -> np.ndarray:
    """Seconds of each step: ``step / f_c``, minus the window's first step when ``mode="window"``."""
    if mode not in TIMESTAMP_MODES:
        raise ValueError(f"timestamp mode must be one of {TIMESTAMP_MODES}, got {mode!r}")
    steps = np.asarray(steps, dtype=np.int64)
    if steps.size == 0:
        return np.zeros(0, np.float64)
    origin = steps[0] if mode == "window" else 0
    return (steps - origin).astype(np.float64) / float(control_hz)


def temporal_patches(n_frames: int, temporal_patch: int = 2) -> list[tuple[int, ...]]:
    """Groups frame positions ``0..n-1`` into temporal patches of ``temporal_patch`` frames.

    A trailing incomplete patch repeats its last frame (the Qwen-VL processors pad the same way).

    >>> temporal_patches(5)
    [(0, 1), (2, 3), (4, 4)]
    """
    out = []
    for start in range(0, n_frames, temporal_patch):
        group = list(range(start, min(start + temporal_patch, n_frames)))
        group += [group[-1]] * (temporal_patch - len(group))
        out.append(tuple(group))
    return out


def patch_timestamps(timestamps_s: np.ndarray, temporal_patch: int = 2) -> np.ndarray:
    """Timestamp of each temporal patch: the mean of its frames' timestamps (Qwen3-VL convention)."""
    ts = np.asarray(timestamps_s, dtype=np.float64)
    return np.array([ts[list(g)].mean() for g in temporal_patches(len(ts), temporal_patch)], np.float64)


def span_steps(window_s: float, config: MemoryConfig) -> int:
    """Frames a window of ``window_s`` seconds holds at the suite's video rate: ``round(T * f_v)``, >= 1."""
    return max(1, int(round(window_s * config.video_fps)))
