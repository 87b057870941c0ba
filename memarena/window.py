"""Window arithmetic of the native history (paper, Eq. 1), as pure functions of integers.

At a decision at control step ``t`` the native window is

    V_t = (o_{t-(K-1)s}, ..., o_{t-s}, o_t),     K = T_w * f_v,  s = round(f_c / f_v),

restricted to steps ``>= 0`` (an episode younger than ``T_w`` yields a shorter clip). Frame ``j`` is
part of the window at ``t`` iff ``0 <= t - j <= (K-1)s`` and ``(t - j) % s == 0``.

Timestamps are plaintext seconds, ``step / f_c``: window-relative (``"window"``, the deployed
default: 0 = first frame of the window) or episode-absolute (``"absolute"``, the SWA variant's
convention, immutable once emitted).

Retention. Decisions may fall on any step (a chunk may be cut short, a suite may yield several
frames per step), so a frame ``j`` can still be returned at some future decision ``t' >= t`` iff
``j >= t - (K-1)s``: choosing ``t' = j + m*s`` for the right ``m`` puts it on that decision's grid.
No tighter rule holds without knowing future decision times, so a native memory keeps exactly the
frames of the last ``(K-1)s + 1`` steps (:func:`retention_span`); that bound does not grow with the
episode.
"""

from __future__ import annotations

import numpy as np

from memarena.suites import MemoryConfig

TIMESTAMP_MODES = ("window", "absolute")


def window_steps(t: int, max_frames: int, stride: int) -> np.ndarray:
    """Control steps of the window ending at ``t``, oldest first, ``t`` last; only steps ``>= 0``.

    >>> window_steps(25, 4, 10).tolist()
    [5, 15, 25]
    """
    if t < 0:
        raise ValueError(f"decision step must be >= 0, got {t}")
    if max_frames < 1 or stride < 1:
        raise ValueError(f"need max_frames >= 1 and stride >= 1, got K={max_frames}, s={stride}")
    n = min(max_frames, t // stride + 1)
    return t - stride * np.arange(n - 1, -1, -1, dtype=np.int64)


def config_window_steps(t: int, config: MemoryConfig) -> np.ndarray:
    """:func:`window_steps` with ``K`` and ``s`` of a suite's :class:`MemoryConfig`."""
    return window_steps(t, config.max_frames, config.stride)


def retention_span(max_frames: int, stride: int) -> int:
    """Steps a native memory must keep: ``(K-1)s + 1`` (see the module docstring)."""
    return (max_frames - 1) * stride + 1


def in_window(j: int, t: int, max_frames: int, stride: int) -> bool:
    """Whether frame ``j`` is part of the window at decision ``t``."""
    d = t - j
    return j >= 0 and 0 <= d <= (max_frames - 1) * stride and d % stride == 0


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
