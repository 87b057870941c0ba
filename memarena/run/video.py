"""Episode videos: one MP4 per episode, encoded off the control loop.

``--record-video`` chooses which episodes get one:

- ``none`` (default): no video.
- ``failures``: every episode that did not succeed (crashed ones included, up to the crash).
- ``all``: every episode.
- ``first:N``: the first N episodes of every task (``episode_index < N``), the same files whatever
  the worker count, backend or shard.

Each frame of the video is the suite's history camera with its current cameras to the right, side by
side (padded with black to one height), at the suite's control rate ``f_c``. Frames go through a
bounded queue to a background thread that composes and encodes them, so the simulator and the policy
never wait on the encoder (they wait only when the queue is full, which bounds the memory a slow disk
can take). The file is written as ``.<name>.tmp.mp4`` and renamed when complete, so
``videos/<EpisodeKey.id>.mp4`` is either whole or absent; its path (relative to the run directory)
and sha256 go into the row's ``video_path`` and ``video_sha256``.

Encoders, first found wins: imageio with its ffmpeg plugin (``imageio[ffmpeg]``, which ships an
ffmpeg binary in its wheel), then PyAV (``av``). Both write H.264 in yuv420p.
"""

from __future__ import annotations

import hashlib
import os
import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from memarena.episode import EpisodeKey, Frame
from memarena.errors import NotInstalled, UsageError

VIDEO_DIR = "videos"
INSTALL_HINT = "pip install 'imageio[ffmpeg]' (or: pip install av), or pip install 'memarena[video]'"


@dataclass(frozen=True)
class VideoMode:
    """Which episodes get a video: ``kind`` in none/failures/all/first, ``n`` for ``first:N``."""

    kind: str = "none"
    n: int = 0

    @property
    def enabled(self) -> bool:
        return self.kind != "none"

    def wants(self, key: EpisodeKey) -> bool:
        """Whether to start recording ``key`` (``failures`` records all and keeps only the failed)."""
        if self.kind == "none":
            return False
        return key.episode_index < self.n if self.kind == "first" else True

    def keeps(self, success: bool) -> bool:
        return self.kind != "failures" or not success

    def __str__(self) -> str:
        return f"first:{self.n}" if self.kind == "first" else self.kind


def parse_mode(spec: str | None) -> VideoMode:
    """``none`` | ``failures`` | ``all`` | ``first:N`` (N >= 1)."""
    text = (spec or "none").strip().lower()
    if text in ("none", "failures", "all"):
        return VideoMode(text)
    kind, sep, n = text.partition(":")
    if kind == "first" and sep and n.isdigit() and int(n) >= 1:
        return VideoMode("first", int(n))
    raise UsageError(f"--record-video must be none, failures, all or first:N (N >= 1), got {spec!r}")


def encoder_name() -> str | None:
    """The encoder that will be used ('imageio-ffmpeg' or 'pyav'), or None when neither is installed."""
    try:
        import imageio  # noqa: F401
        import imageio_ffmpeg  # noqa: F401

        return "imageio-ffmpeg"
    except ImportError:
        pass
    try:
        import av  # noqa: F401

        return "pyav"
    except ImportError:
        return None


def require_encoder() -> str:
    name = encoder_name()
    if name is None:
        raise NotInstalled(f"--record-video needs a video encoder and none is installed. {INSTALL_HINT}")
    return name


def compose(frame: Frame) -> np.ndarray:
    """The history image with the current cameras to its right (sorted by name), one height."""
    images = [np.asarray(frame.history_image)] + [np.asarray(frame.current_images[k]) for k in sorted(frame.current_images)]
    images = [_rgb(im) for im in images]
    height = max(im.shape[0] for im in images)
    padded = [im if im.shape[0] == height else np.pad(im, ((0, height - im.shape[0]), (0, 0), (0, 0))) for im in images]
    return np.concatenate(padded, axis=1)


def _rgb(image: np.ndarray) -> np.ndarray:
    if image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8) if image.max(initial=0) > 1.0 else (np.clip(image, 0, 1) * 255).astype(np.uint8)
    if image.ndim == 2:
        image = image[..., None]
    if image.shape[2] == 1:
        image = np.repeat(image, 3, axis=2)
    return image[..., :3]


def _fit(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``image`` cropped or padded to (H, W): every frame of a video has the first frame's size."""
    h, w = shape
    image = image[:h, :w]
    if image.shape[:2] != (h, w):
        image = np.pad(image, ((0, h - image.shape[0]), (0, w - image.shape[1]), (0, 0)))
    return image


class _ImageioWriter:
    def __init__(self, path: Path, fps: float):
        import imageio.v2 as iio

        self._w = iio.get_writer(str(path), format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p",
                                 macro_block_size=1, ffmpeg_log_level="error", output_params=["-threads", "1"])

    def write(self, image: np.ndarray) -> None:
        self._w.append_data(image)

    def close(self) -> None:
        self._w.close()


class _PyAVWriter:
    def __init__(self, path: Path, fps: float):
        import av

        self._c = av.open(str(path), mode="w")
        self._s = self._c.add_stream("libx264", rate=max(1, round(fps)))
        self._s.pix_fmt = "yuv420p"
        self._s.thread_count = 1
        self._av = av
        self._sized = False

    def write(self, image: np.ndarray) -> None:
        if not self._sized:
            self._s.height, self._s.width = image.shape[:2]
            self._sized = True
        for packet in self._s.encode(self._av.VideoFrame.from_ndarray(image, format="rgb24")):
            self._c.mux(packet)

    def close(self) -> None:
        for packet in self._s.encode():
            self._c.mux(packet)
        self._c.close()


def _open_writer(path: Path, fps: float) -> Any:
    name = require_encoder()
    return _ImageioWriter(path, fps) if name == "imageio-ffmpeg" else _PyAVWriter(path, fps)


_STOP = object()


class EpisodeVideo:
    """One episode's MP4, encoded by a background thread.

    ``add(frame)`` enqueues a copy of the frame's images and returns at once; ``finish()`` waits for
    the encoder, renames the file into place and returns its sha256; ``discard()`` drops it. An
    encoder failure never fails the episode: ``finish()`` then returns None and ``error`` says why.
    """

    def __init__(self, path: Path, fps: float, max_queue: int = 256):
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.stem}.tmp{self.path.suffix}")
        self.fps = float(fps)
        self.error: str | None = None
        self.frames = 0
        self._q: queue.Queue = queue.Queue(maxsize=max_queue)
        self._thread = threading.Thread(target=self._encode, name=f"video-{self.path.stem}", daemon=True)
        self._thread.start()

    def add(self, frame: Frame) -> None:
        if self.error is not None:
            return
        images = (np.array(frame.history_image, copy=True), {k: np.array(v, copy=True) for k, v in frame.current_images.items()})
        self._q.put(images)

    def _encode(self) -> None:
        writer, shape, stopped = None, None, False
        try:
            while True:
                item = self._q.get()
                if item is _STOP:
                    stopped = True
                    break
                history, current = item
                image = compose(Frame(0, 0.0, history, current))
                if writer is None:
                    shape = (image.shape[0] + image.shape[0] % 2, image.shape[1] + image.shape[1] % 2)
                    self.tmp.parent.mkdir(parents=True, exist_ok=True)
                    writer = _open_writer(self.tmp, self.fps)
                writer.write(np.ascontiguousarray(_fit(image, shape)))
                self.frames += 1
            if writer is not None:
                w, writer = writer, None
                w.close()
        except Exception as exc:  # noqa: BLE001 - an encoder failure is recorded, never raised into the episode
            self.error = f"{type(exc).__name__}: {exc}"
            if writer is not None:
                try:
                    writer.close()
                except Exception:  # noqa: BLE001
                    pass
            while not stopped:  # drain so add() never blocks on a dead encoder
                stopped = self._q.get() is _STOP

    def _stop(self) -> None:
        self._q.put(_STOP)
        self._thread.join()

    def finish(self) -> str | None:
        """Completes the file; returns its sha256, or None (with ``error`` set) if it could not be written."""
        self._stop()
        if self.error is None and self.frames == 0:
            self.error = "no frames"
        if self.error is not None:
            self.tmp.unlink(missing_ok=True)
            return None
        try:
            digest = hashlib.sha256()
            with open(self.tmp, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    digest.update(block)
                os.fsync(fh.fileno())
            os.replace(self.tmp, self.path)
        except OSError as exc:
            self.error = f"{type(exc).__name__}: {exc}"
            self.tmp.unlink(missing_ok=True)
            return None
        return digest.hexdigest()

    def discard(self) -> None:
        self._stop()
        self.tmp.unlink(missing_ok=True)


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def clean_stale(run_dir: Path) -> None:
    """Removes half-written videos left by a writer killed mid-episode."""
    vdir = Path(run_dir) / VIDEO_DIR
    if vdir.is_dir():
        for stale in vdir.glob(".*.tmp.mp4"):
            stale.unlink(missing_ok=True)
