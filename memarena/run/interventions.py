"""History interventions: edits applied between ``write`` and ``read``, never inside the simulator.

Spec strings (``memarena run --intervene SPEC``), combinable with ``+``::

    mask:10-20s                 history frames with 10 <= t < 20 s become uniform gray (128)
    replace:10-20s@donor.npz    history frames with 10 <= t < 20 s become the donor's frames
    replace:10-20s              ... a deterministic synthetic donor (see below)
    truncate:2s                 the video keeps its last round(2 * f_v) frames
    shuffle                     the video's frames (all but the current one) in a random order
    zero-timestamps             every timestamp of the video set to 0
    current-only                the memory sees the current frame only

What acts where:

* ``mask`` / ``replace`` edit frames *as written* (the history camera image; current cameras,
  proprioception and the actor's own view of the frame are untouched), so they work for every
  interface that reads pixels: native, retrieval, compression, recurrent, symbolic. A memory that
  reads ground truth (``reads_privileged``, e.g. ``symbolic-gt``) is refused: pixels edits cannot
  reach it. ``t`` is the frame's episode time ``Frame.t``; the span is half-open ``[start, end)``.
* ``truncate`` / ``shuffle`` / ``zero-timestamps`` edit the ``VideoContext`` at read time and are
  refused for memories whose context is not a video (``context_kind``; a memory that does not
  declare one is checked at its first read). ``truncate`` recomputes window-relative timestamps
  from the new first frame; ``shuffle`` permutes ``frames`` (and ``steps``, for provenance) while
  the timestamp labels keep their positions, as a backbone's processor would label a reordered
  clip, and keeps the current frame last; the permutation comes from
  ``key.rng("intervention.shuffle.<step>")``.
* ``current-only`` drops every write and, at each read, resets the memory and writes the current
  frame alone before reading: for any interface, the context built from the current frame only.
  It cannot be combined with the video edits (one frame has no order, span or timestamps to edit).

Application order is fixed (and is the canonical name's order): frame edits in the order given,
then truncate, shuffle, zero-timestamps, current-only.

Donors. ``@path.npz`` holds ``frames`` (N, H, W, 3) uint8 and either ``t`` (N,) seconds or
``control_hz`` (else the suite's ``f_c``); a frame at time ``t`` is replaced by the donor frame
nearest to the same time ``t`` (clamped to the donor's ends) and resized (nearest neighbour) to the
written frame's size. :func:`save_donor` writes such a file from recorded frames. Without a path,
the synthetic donor is the episode's own frame with its RGB channels permuted by a non-identity
permutation drawn from ``key.rng("intervention.donor")``: the same layout and motion, different
colour evidence (a red cue becomes, e.g., blue), deterministic in the :class:`EpisodeKey`.
"""

from __future__ import annotations

import dataclasses
import itertools
import re
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from memarena.episode import EpisodeKey, Frame
from memarena.errors import UsageError
from memarena.memory import MemoryContext, MemoryInterface, VideoContext
from memarena.prompt import estimate_tokens
from memarena.suites import MemoryConfig
from memarena.window import span_steps

GRAY = 128
_NUM = r"(\d+(?:\.\d+)?)"
_SPAN = re.compile(rf"^{_NUM}-{_NUM}s$")
_DURATION = re.compile(rf"^{_NUM}s$")
FORMS = ("mask:START-ENDs", "replace:START-ENDs[@donor.npz]", "truncate:SECONDSs", "shuffle", "zero-timestamps",
         "current-only", "none")


def _fmt(x: float) -> str:
    return f"{x:g}"


@dataclass(frozen=True)
class Mask:
    start_s: float
    end_s: float
    kind = "mask"

    def __str__(self) -> str:
        return f"mask:{_fmt(self.start_s)}-{_fmt(self.end_s)}s"


@dataclass(frozen=True)
class Replace:
    start_s: float
    end_s: float
    donor: str | None = None
    kind = "replace"

    def __str__(self) -> str:
        return f"replace:{_fmt(self.start_s)}-{_fmt(self.end_s)}s" + (f"@{self.donor}" if self.donor else "")


@dataclass(frozen=True)
class Truncate:
    window_s: float
    kind = "truncate"

    def __str__(self) -> str:
        return f"truncate:{_fmt(self.window_s)}s"


@dataclass(frozen=True)
class Flag:
    kind: str

    def __str__(self) -> str:
        return self.kind


FRAME_EDITS = ("mask", "replace")
VIDEO_EDITS = ("truncate", "shuffle", "zero-timestamps")
_RANK = {"mask": 0, "replace": 0, "truncate": 1, "shuffle": 2, "zero-timestamps": 3, "current-only": 4}


def _bad(part: str, why: str) -> UsageError:
    return UsageError(f"bad intervention {part!r}: {why}. Expected one of {', '.join(FORMS)}, joined with '+' "
                      f"(e.g. mask:10-20s+zero-timestamps)")


def _span(part: str, text: str) -> tuple[float, float]:
    m = _SPAN.match(text)
    if not m:
        raise _bad(part, f"span {text!r} is not START-ENDs in seconds, e.g. 10-20s")
    a, b = float(m.group(1)), float(m.group(2))
    if not b > a:
        raise _bad(part, f"span end {_fmt(b)} s must be after its start {_fmt(a)} s")
    return a, b


def _parse_part(part: str):
    name, _, arg = part.partition(":")
    if name == "mask":
        return Mask(*_span(part, arg))
    if name == "replace":
        span, _, donor = arg.partition("@")
        a, b = _span(part, span)
        if _ and not donor:
            raise _bad(part, "'@' must be followed by a donor .npz path")
        if donor:
            if not donor.endswith(".npz"):
                raise _bad(part, f"donor {donor!r} must be an .npz file")
            if not Path(donor).is_file():
                raise UsageError(f"intervention {part!r}: donor file {donor!r} does not exist")
        return Replace(a, b, donor or None)
    if name == "truncate":
        m = _DURATION.match(arg)
        if not m or float(m.group(1)) <= 0:
            raise _bad(part, f"duration {arg!r} is not a positive number of seconds, e.g. truncate:2s")
        return Truncate(float(m.group(1)))
    if name in ("shuffle", "zero-timestamps", "current-only"):
        if arg or _:
            raise _bad(part, f"{name} takes no argument")
        return Flag(name)
    raise _bad(part, f"unknown edit {name!r}")


class Intervention:
    """A parsed spec: an ordered tuple of edits. ``str()`` is the canonical name stored in rows."""

    def __init__(self, edits: tuple = ()):
        self.edits = tuple(sorted(edits, key=lambda e: _RANK[e.kind]))  # stable: frame edits keep their order
        self._donors: dict[str, tuple[np.ndarray, np.ndarray | None, float | None]] = {}

    def __str__(self) -> str:
        return "+".join(str(e) for e in self.edits) if self.edits else "none"

    def __repr__(self) -> str:
        return f"Intervention({str(self)!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Intervention) and str(self) == str(other)

    def __hash__(self) -> int:
        return hash(str(self))

    def __bool__(self) -> bool:
        return bool(self.edits)

    @property
    def frame_edits(self) -> tuple:
        return tuple(e for e in self.edits if e.kind in FRAME_EDITS)

    @property
    def video_edits(self) -> tuple:
        return tuple(e for e in self.edits if e.kind in VIDEO_EDITS)

    @property
    def current_only(self) -> bool:
        return any(e.kind == "current-only" for e in self.edits)

    def check(self, memory: Any) -> None:
        """Raises :class:`UsageError` when this intervention means nothing for ``memory``, or when a
        donor file it names cannot be read as a donor (checked at planning, before any episode)."""
        for e in self.frame_edits:
            if isinstance(e, Replace) and e.donor:
                self._donor(e.donor)
        name = getattr(memory, "name", type(memory).__name__)
        if self.frame_edits and getattr(memory, "reads_privileged", False):
            raise UsageError(f"intervention {str(self)!r}: mask/replace edit history images, but memory {name!r} "
                             "is written from ground-truth state, which they cannot reach")
        kind = getattr(memory, "context_kind", None)
        if self.video_edits and kind is not None and kind != "video":
            raise UsageError(f"intervention {str(self)!r}: truncate/shuffle/zero-timestamps edit a video context, "
                             f"but memory {name!r} returns {kind!r} contexts; use mask, replace or current-only")

    def wrap(self, memory: MemoryInterface, key: EpisodeKey) -> MemoryInterface:
        """``memory`` with this intervention applied, for the episode ``key`` (``memory`` itself for "none")."""
        if not self.edits:
            return memory
        self.check(memory)
        return IntervenedMemory(memory, self, key)

    def _donor(self, path: str) -> tuple[np.ndarray, np.ndarray | None, float | None]:
        if path not in self._donors:
            try:
                with np.load(path, allow_pickle=False) as data:
                    frames = np.asarray(data["frames"])
                    times = np.asarray(data["t"], np.float64) if "t" in data.files else None
                    hz = float(data["control_hz"]) if "control_hz" in data.files else None
            except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
                raise UsageError(f"donor {path!r}: expected an .npz with 'frames' (N, H, W, 3) uint8 "
                                 f"({type(exc).__name__}: {exc})") from exc
            if frames.ndim != 4 or frames.shape[-1] < 3 or len(frames) == 0 or 0 in frames.shape:
                raise UsageError(f"donor {path!r}: 'frames' must be (N, H, W, 3), got {frames.shape}")
            if frames.dtype != np.uint8:
                raise UsageError(f"donor {path!r}: 'frames' must be uint8 images, got {frames.dtype}")
            if times is not None and not np.all(np.isfinite(times)):
                raise UsageError(f"donor {path!r}: 't' must be finite seconds")
            if times is not None and times.shape != (len(frames),):
                raise UsageError(f"donor {path!r}: 't' must have shape ({len(frames)},), got {times.shape}")
            self._donors[path] = (frames[..., :3].astype(np.uint8), times, hz)
        return self._donors[path]


def parse(spec: str | None) -> Intervention:
    """Parses a spec string (module docstring); raises :class:`UsageError` with the expected forms."""
    spec = (spec or "").strip()
    if spec in ("", "none"):
        return Intervention(())
    parts = [p.strip() for p in spec.split("+")]
    if any(not p for p in parts):
        raise _bad(spec, "empty edit between '+'")
    edits = [_parse_part(p) for p in parts]
    kinds = [e.kind for e in edits]
    for k in ("truncate", "shuffle", "zero-timestamps", "current-only"):
        if kinds.count(k) > 1:
            raise _bad(spec, f"{k} given more than once")
    if "current-only" in kinds and any(k in VIDEO_EDITS for k in kinds):
        raise _bad(spec, "current-only leaves one frame, so truncate/shuffle/zero-timestamps mean nothing with it")
    return Intervention(tuple(edits))


def save_donor(path: str | Path, frames: list[Frame], control_hz: float | None = None) -> Path:
    """Writes recorded frames as a donor file for ``replace:...@path``."""
    path = Path(path)
    arrays: dict[str, Any] = {"frames": np.stack([f.history_image for f in frames]).astype(np.uint8),
                              "t": np.array([f.t for f in frames], np.float64)}
    if control_hz is not None:
        arrays["control_hz"] = np.float64(control_hz)
    np.savez_compressed(path, **arrays)
    return path


def _resize(image: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    h, w = shape[:2]
    if image.shape[:2] == (h, w):
        return image
    ys = (np.arange(h) * image.shape[0]) // h
    xs = (np.arange(w) * image.shape[1]) // w
    return image[ys][:, xs]


class IntervenedMemory:
    """A memory seen through an :class:`Intervention` for one episode; forwards everything else."""

    def __init__(self, inner: MemoryInterface, intervention: Intervention, key: EpisodeKey):
        self.inner, self.intervention, self.key = inner, intervention, key
        self.name = inner.name
        self.reads_privileged = inner.reads_privileged
        self.context_kind = getattr(inner, "context_kind", None)
        self.config: MemoryConfig | None = None
        self.instruction = ""
        perms = [p for p in itertools.permutations(range(3)) if p != (0, 1, 2)]
        self._perm = list(perms[int(key.rng("intervention.donor").integers(len(perms)))])

    def __getattr__(self, attr: str) -> Any:  # module, parameters(), stored_steps(), ...
        if attr == "inner":
            raise AttributeError(attr)
        return getattr(self.inner, attr)

    # -- frame edits -------------------------------------------------------------------------------
    def edit_frame(self, frame: Frame) -> Frame:
        image = frame.history_image
        for e in self.intervention.frame_edits:
            if not (e.start_s <= frame.t < e.end_s):
                continue
            if isinstance(e, Mask):
                image = np.full_like(image, GRAY)
            elif e.donor is None:
                image = np.ascontiguousarray(image[..., self._perm])
            else:
                image = self._donor_frame(e.donor, frame.t, image.shape)
        return frame if image is frame.history_image else replace(frame, history_image=image)

    def _donor_frame(self, path: str, t: float, shape: tuple[int, ...]) -> np.ndarray:
        frames, times, hz = self.intervention._donor(path)
        if times is None:
            rate = hz or (self.config.control_hz if self.config else 1.0)
            times = np.arange(len(frames), dtype=np.float64) / rate
        return _resize(frames[int(np.argmin(np.abs(times - t)))], shape)

    # -- the protocol ------------------------------------------------------------------------------
    def reset(self, instruction: str, config: MemoryConfig) -> None:
        self.instruction, self.config = instruction, config
        self.inner.reset(instruction, config)

    def write(self, frame: Frame) -> None:
        if not self.intervention.current_only:
            self.inner.write(self.edit_frame(frame))

    def read(self, now: Frame) -> MemoryContext:
        now = self.edit_frame(now)
        if self.intervention.current_only:
            self.inner.reset(self.instruction, self.config)
            self.inner.write(now)
        ctx = self.inner.read(now)
        if not self.intervention.video_edits:
            return ctx
        if not isinstance(ctx, VideoContext):
            raise UsageError(f"intervention {str(self.intervention)!r}: memory {self.name!r} returned a "
                             f"{type(ctx).__name__}, but truncate/shuffle/zero-timestamps need a VideoContext")
        ctx = self.edit_video(ctx, now)
        return replace(ctx, token_estimate=estimate_tokens(ctx, self.config, getattr(self.inner, "resolution", "production")))

    def edit_video(self, ctx: VideoContext, now: Frame) -> VideoContext:
        frames, steps, ts = ctx.frames, ctx.steps, ctx.timestamps_s
        for e in self.intervention.video_edits:
            if isinstance(e, Truncate):
                k = span_steps(e.window_s, self.config)
                frames, steps, ts = frames[-k:], steps[-k:], ts[-k:]
                if ctx.timestamp_mode == "window" and len(ts):
                    ts = ts - ts[0]
            elif e.kind == "shuffle":
                n = len(frames)
                if n > 2:
                    order = np.concatenate([self.key.rng(f"intervention.shuffle.{now.step}").permutation(n - 1), [n - 1]])
                    frames, steps = frames[order], steps[order]
            elif e.kind == "zero-timestamps":
                ts = np.zeros_like(ts)
        return dataclasses.replace(ctx, frames=frames, steps=steps, timestamps_s=ts)

    def nbytes(self) -> int:
        return self.inner.nbytes()
