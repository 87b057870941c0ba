"""``memarena collect``: record episodes from the real simulator for training and probing readers.

One compressed ``.npz`` per episode (``<task>__<index>__<seed>.npz``) holding every frame the
adapter yielded, in order (on a suite whose history stride ``s`` is above 1, e.g. ``mikasa-long``,
only the frames a memory keeps or a decision reads: the samples ``step % s == 0`` and the decision
steps ``step % n_e == 0``; the others are neither rendered nor stored):

* ``history`` (T, H, W, 3) uint8 — the history camera; ``wrist`` (T, H, W, 3) uint8 — the current camera;
* ``proprio`` (T, P) float32; ``steps`` (T,) int64; ``t`` (T,) float64 seconds;
* ``latent`` (T, ...) — the task's memory query read from ``privileged`` at every frame
  (:mod:`memarena.reference.latents`);
* ``privileged`` (T,) JSON strings — the frame's privileged state in plain lists (what
  ``symbolic-gt`` writes from when training replays the episode);
* ``meta`` — a JSON string: suite, task, index, seed, motion, instruction, success, steps.

Motion (per episode, drawn from the key): ``oracle`` (the suite's privileged oracle), ``noisy``
(the oracle plus Gaussian noise on the position deltas) or ``random`` (uniform deltas), in
proportions ``motion_mix`` — so a reader sees the cue with the arm in many poses, not only the
oracle's. Episodes end at the suite's success rule (success-once ends them) or the step limit, as in
a run. Seeds are ``seed_start + i`` (default: far from the protocol's seeds, so evaluation episodes
stay held out); with ``cover``, also the later seeds that show an answer the block shows too seldom
(:func:`cover_seeds`), each under its own index ``seed - seed_start``.
"""

from __future__ import annotations

import json
import math
import time
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from memarena.demand import RENDER_ALL, RENDER_NONE
from memarena.episode import EpisodeKey, Frame
from memarena.errors import UnknownName, UsageError
from memarena.policies.learned import downsample
from memarena.reference.latents import has_latent, latent_for
from memarena.registry import SUITES, load_object
from memarena.run.loop import run_episode
from memarena.suites import MemoryConfig
from memarena.window import is_decision, is_sample

TRAIN_SEED_START = 10_000
PROBE_SEED_START = 20_000
MOTION_MIX = {"oracle": 0.5, "noisy": 0.3, "random": 0.2}


def plain_privileged(p: Mapping[str, Any]) -> Any:
    """A JSON-able copy (arrays -> nested lists, numpy scalars -> Python numbers)."""
    if isinstance(p, Mapping):
        return {str(k): plain_privileged(v) for k, v in p.items()}
    if isinstance(p, np.ndarray):
        return p.tolist()
    if isinstance(p, np.generic):
        return p.item()
    if isinstance(p, list | tuple):
        return [plain_privileged(v) for v in p]
    if p is None or isinstance(p, str | int | float | bool):
        return p
    return str(p)


def load_privileged(text: str) -> dict[str, Any]:
    """Inverse of :func:`plain_privileged` as far as the consumers need: lists of numbers become arrays."""
    def arr(v):
        if isinstance(v, dict):
            return {k: arr(x) for k, x in v.items()}
        if isinstance(v, list):
            try:
                a = np.asarray(v)
                if a.dtype.kind in "fiub":
                    return a
            except ValueError:
                pass
            return [arr(x) for x in v]
        return v
    return arr(json.loads(text))


def _motion(key: EpisodeKey, mix: Mapping[str, float]) -> str:
    names = list(mix)
    p = np.asarray([mix[n] for n in names], np.float64)
    return names[int(key.rng("collect.motion").choice(len(names), p=p / p.sum()))]


def recorded(step: int, memory: MemoryConfig | None) -> bool:
    """Whether a recording keeps control step ``step``: a sample of the history stream or a decision
    of the card's schedule (every ``n_e`` steps), the only frames a memory keeps or a decision reads.
    With stride 1 (or no configuration) that is every step."""
    if memory is None or memory.stride == 1:
        return True
    return is_sample(step, memory.stride) or is_decision(step, memory.execute_steps)


def record_episode(adapter: Any, oracle: Any, key: EpisodeKey, max_steps: int, motion: str,
                   success_rule: str = "once", memory: MemoryConfig | None = None) -> dict[str, Any]:
    """Runs one episode (the runner's loop, one action per decision) and returns its arrays (see the
    module docstring). With a ``memory`` configuration of stride > 1, only the :func:`recorded` steps
    are rendered (all cameras) and kept; the oracle acts at every step from privileged state."""
    spec = latent_for(key.task)
    rng = key.rng("collect.noise")
    all_frames: list[Frame] = []
    sparse = memory is not None and memory.stride > 1

    def keep(frames) -> None:
        all_frames.extend(f for f in frames if recorded(f.step, memory))

    def start(frames, instruction: str) -> None:
        oracle.reset(key, instruction, adapter.action_spec)
        keep(frames)

    def decide(current: Frame) -> np.ndarray:
        action = np.asarray(oracle.act(None, current), np.float32).reshape(-1, adapter.action_spec.dim)[0].copy()
        if motion == "noisy":
            action[:3] += rng.normal(0.0, 0.35, 3).astype(np.float32)
        elif motion == "random":
            action[:3] = rng.uniform(-1.0, 1.0, 3).astype(np.float32)
        return action[None]

    request = (lambda step, decision: RENDER_ALL if recorded(step, memory) else RENDER_NONE) if sparse else None
    out = run_episode(adapter, key, max_steps=max_steps, success_rule=success_rule, execute_steps=1, start=start,
                      decide=decide, observe=keep, request=request)
    instruction, success, steps = out.instruction, out.success, out.steps
    latent = np.stack([spec.value(f.privileged) for f in all_frames])
    meta = {"suite": key.suite, "task": key.task, "episode_index": key.episode_index, "seed": key.seed,
            "motion": motion, "instruction": instruction, "success": success, "steps": steps}
    return {
        "history": np.stack([f.history_image for f in all_frames]).astype(np.uint8),
        "wrist": np.stack([next(iter(f.current_images.values())) if f.current_images else np.zeros((1, 1, 3), np.uint8)
                           for f in all_frames]).astype(np.uint8),
        "proprio": np.stack([np.asarray(f.proprio, np.float32) for f in all_frames]),
        "steps": np.asarray([f.step for f in all_frames], np.int64),
        "t": np.asarray([f.t for f in all_frames], np.float64),
        "latent": latent,
        "privileged": np.asarray([json.dumps(plain_privileged(f.privileged)) for f in all_frames]),
        "meta": np.asarray(json.dumps(meta)),
    }


def parse_motion(text: str) -> dict[str, float]:
    """``--motion oracle=0.5,noisy=0.3,random=0.2`` as a checked mix (:func:`check_motion_mix`)."""
    mix: dict[str, Any] = {}
    for part in (p.strip() for p in text.split(",")):
        name, sep, value = part.partition("=")
        if not sep or not name.strip():
            raise UsageError(f"--motion must be NAME=P,... (e.g. oracle=0.5,noisy=0.3,random=0.2), got {part!r}")
        try:
            mix[name.strip()] = float(value)
        except ValueError:
            raise UsageError(f"--motion {name.strip()}={value!r}: P must be a number") from None
    return check_motion_mix(mix)


def check_motion_mix(mix: Mapping[str, Any]) -> dict[str, float]:
    """Motion names of :data:`MOTION_MIX` with finite, non-negative weights, not all zero."""
    for name, weight in mix.items():
        if name not in MOTION_MIX:
            raise UnknownName("motion", name, MOTION_MIX)
        if isinstance(weight, bool) or not isinstance(weight, int | float) or not math.isfinite(weight) or weight < 0:
            raise UsageError(f"--motion {name}={weight!r}: a weight must be a finite number >= 0")
    if not mix or sum(mix.values()) <= 0:
        raise UsageError("--motion needs at least one weight above 0")
    return {name: float(weight) for name, weight in mix.items()}


MAX_SEED = 2**32 - 1  # simulators take 32-bit seeds


def _check_collect_args(episodes: int, seed_start: int, output: Path) -> None:
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {episodes!r}")
    if isinstance(seed_start, bool) or not isinstance(seed_start, int) or not 0 <= seed_start <= MAX_SEED - episodes:
        raise UsageError(f"--seed-start must be a whole number in [0, {MAX_SEED - episodes}], got {seed_start!r}")
    if output.exists() and not output.is_dir():
        raise UsageError(f"--output {output} is a file; collect writes a directory of .npz episodes")


def collect(suite: str, tasks: list[str] | None, episodes: int, output: Path, seed_start: int = TRAIN_SEED_START,
            motion_mix: Mapping[str, float] | None = None, log=print, compact: bool = False, cover: int = 0) -> list[Path]:
    """Records ``episodes`` episodes of each task into ``output``; skips files already there (resumable).
    ``compact`` writes each episode's compact copy (:func:`compact_arrays`) instead of the full recording.
    ``cover`` > 0 then records, per task, the further seeds :func:`cover_seeds` picks so that every
    answer of its memory query is shown by at least ``cover`` episodes (a reader never trained on an
    answer reads it as another). Every argument is checked before the simulator starts or ``output``
    is made."""
    spec = SUITES.get(suite)
    output = Path(output)
    _check_collect_args(episodes, seed_start, output)
    if isinstance(cover, bool) or not isinstance(cover, int) or cover < 0:
        raise UsageError(f"--cover must be a whole number >= 0 (episodes that show each answer), got {cover!r}")
    mix = check_motion_mix(motion_mix) if motion_mix is not None else dict(MOTION_MIX)
    names = tasks or [t.name for t in spec.card.tasks if has_latent(t.name)]
    for task in names:
        spec.card.task(task)  # an unknown task: a usage error with the nearest names
        latent_for(task)  # a task without a memory query
    if not spec.oracle:
        raise UsageError(f"collect records with the suite's oracle; suite {spec.name!r} declares none")
    output.mkdir(parents=True, exist_ok=True)
    adapter = load_object(spec.adapter)(spec, **spec.adapter_options)
    oracle = load_object(spec.oracle)(spec)
    written: list[Path] = []
    try:
        for task in names:
            max_steps = spec.card.task(task).max_steps
            keys = [EpisodeKey(spec.name, task, i, seed_start + i) for i in range(episodes)]
            made = False
            query = latent_for(task)
            if cover and query.kind != "continuous":
                adapter.make(task)
                made = True
                extra = cover_seeds(lambda seed: answer_at_reset(adapter, spec.name, task, seed - seed_start, seed),
                                    seed_start, episodes, query.n, cover, log=log)
                keys += [EpisodeKey(spec.name, task, seed - seed_start, seed) for seed in extra]
                log(f"{task}: {_count(len(extra), 'more seed')}, so that every answer is shown by at least "
                    f"{_count(cover, 'episode')}" + (f" ({', '.join(map(str, extra))})" if extra else ""))
            elif cover:
                log(f"{task}: its answer is continuous; --cover has no classes to cover")
            todo = [k for k in keys if not (output / f"{k.id}.npz").exists()]
            written += [output / f"{k.id}.npz" for k in keys if k not in todo]
            if not todo:
                continue
            if not made:
                adapter.make(task)
            for key in todo:
                t0 = time.perf_counter()
                motion = _motion(key, mix)
                arrays = record_episode(adapter, oracle, key, max_steps, motion, spec.card.success, spec.memory)
                if compact:
                    arrays = compact_arrays(arrays | {"meta": json.loads(str(arrays["meta"]))})
                path = output / f"{key.id}.npz"
                tmp = path.with_name(f".{path.stem}.tmp.npz")
                np.savez_compressed(tmp, **arrays)
                tmp.rename(path)
                written.append(path)
                meta = json.loads(str(arrays["meta"]))
                log(f"{key.id}: {motion}, {meta['steps']} steps, success={meta['success']}, "
                    f"{time.perf_counter() - t0:.1f}s")
    finally:
        adapter.close()
    return written


def answer_at_reset(adapter: Any, suite: str, task: str, index: int, seed: int) -> np.ndarray:
    """The answer of ``task``'s memory query for one seed, read from the privileged state at reset
    (nothing rendered where the adapter renders on demand): what the episode's recorded ``latent``
    holds, for the cost of a reset. ``adapter`` has made ``task``."""
    key = EpisodeKey(suite, task, index, seed)
    frames, _ = adapter.reset(key, render=RENDER_NONE) if getattr(adapter, "renders_on_demand", False) else adapter.reset(key)
    return latent_for(task).value(frames[-1].privileged)


COVER_SCAN = 10_000  # seeds looked at beyond the block before --cover gives up on an answer


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def cover_seeds(answer, seed_start: int, episodes: int, n: int, cover: int, scan: int = COVER_SCAN,
                log=print) -> list[int]:
    """Seeds after the block ``seed_start .. seed_start + episodes - 1`` to record so that each of
    the ``n`` answers is shown by at least ``cover`` episodes: ``answer(seed)`` gives a seed's answer
    (a class, or the classes of a set or sequence); the block's answers are counted, then later
    seeds are taken, in order, while they show an answer still short of ``cover``. The same
    arguments pick the same seeds, so a covered collection resumes like any other. Answers still
    short after ``scan`` seeds (an answer the task never draws) are named in a warning."""
    counts = np.zeros(n, np.int64)

    def shown(seed: int) -> set[int]:
        return {int(v) for v in np.asarray(answer(seed)).reshape(-1) if 0 <= int(v) < n}

    for seed in range(seed_start, seed_start + episodes):
        for c in shown(seed):
            counts[c] += 1
    picks: list[int] = []
    last = min(seed_start + episodes + scan, MAX_SEED + 1)
    for seed in range(seed_start + episodes, last):
        if (counts >= cover).all():
            break
        classes = shown(seed)
        if any(counts[c] < cover for c in classes):
            picks.append(seed)
            for c in classes:
                counts[c] += 1
    short = [c for c in range(n) if counts[c] < cover]
    if short:
        log(f"warning: answers {short} are shown by fewer than {_count(cover, 'episode')} after "
            f"{_count(last - seed_start, 'seed')}")
    return picks


# the arrays every recorded episode holds (see the module docstring), and what its meta must say
EPISODE_ARRAYS = ("history", "wrist", "proprio", "steps", "t", "latent", "privileged", "meta")
_META_FIELDS = (("suite", str), ("task", str), ("episode_index", int), ("seed", int))


def load_episode(path: Path) -> dict[str, Any]:
    """An episode file as a dict of arrays plus ``meta`` (a dict).

    The file must be what :func:`collect` writes: a ``.npz`` (never unpickled) holding every array
    of :data:`EPISODE_ARRAYS` as plain (non-object) arrays of one length, and a ``meta`` JSON object
    naming its suite, task, index and seed. Anything else is a usage error naming the file."""
    def bad(why: str) -> UsageError:
        return UsageError(f"{path} is not a recorded episode of `memarena collect`: {why}")

    if not zipfile.is_zipfile(path):
        raise bad("not a .npz archive (a zip of arrays)")
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except (OSError, EOFError, zipfile.BadZipFile) as exc:
        raise bad(f"not a readable .npz ({type(exc).__name__}: {exc})") from None
    except ValueError as exc:  # object arrays (allow_pickle=False), or a member numpy cannot parse
        raise bad(' '.join(str(exc).split())[:200]) from None
    missing = [k for k in EPISODE_ARRAYS if k not in out]
    if missing:
        raise bad(f"no {', '.join(missing)}")
    try:
        meta = json.loads(str(out["meta"]))
    except json.JSONDecodeError as exc:
        raise bad(f"meta is not JSON ({exc})") from None
    if not isinstance(meta, dict) or any(not isinstance(meta.get(k), t) or isinstance(meta.get(k), bool)
                                         for k, t in _META_FIELDS):
        raise bad("meta must be a JSON object with suite, task, episode_index and seed")
    lengths = {k: len(out[k]) for k in EPISODE_ARRAYS if k != "meta" and out[k].ndim}
    if len(set(lengths.values())) != 1 or 0 in lengths.values():
        raise bad(f"its arrays disagree in length ({lengths})")
    out["meta"] = meta
    return out


def episode_files(data: Path | list[Path], tasks: list[str] | None = None) -> list[Path]:
    dirs = [data] if isinstance(data, str | Path) else list(data)
    files: list[Path] = []
    for d in dirs:
        d = Path(d)
        if not d.exists():
            raise UsageError(f"--data {d}: no such file or directory")
        files += sorted(d.glob("*.npz")) if d.is_dir() else [d]
    files = [f for f in files if not f.name.startswith(".")]
    if tasks:
        files = [f for f in files if any(f.name.startswith(_safe(t) + "__") for t in tasks)]
    return files


def _safe(task: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in task)


COMPACT_SIZE = 64  # the reader's input side (pixels)


def compact_arrays(ep: Mapping[str, Any], thumb: int = COMPACT_SIZE) -> dict[str, np.ndarray]:
    """The arrays of an episode's compact copy (``ep`` as :func:`load_episode` gives it): history
    frames at the reader's input size (nearest-neighbour, the same pixels every interface's 64x64
    downsampling picks, so reads and training are identical), the current camera dropped (the reader
    does not read it), everything else kept. About 2% of the size of the full recording."""
    hist = np.stack([downsample(h, thumb) for h in ep["history"]])
    out = {k: v for k, v in ep.items() if k not in ("history", "wrist", "meta")}
    return {"history": hist, "wrist": np.zeros((len(hist), 1, 1, 3), np.uint8),
            "meta": np.asarray(json.dumps(dict(ep["meta"]) | {"compact": thumb})), **out}


def compact(src: Path, dst: Path, thumb: int = COMPACT_SIZE) -> Path:
    """Writes the compact copy of the recorded episode ``src`` to ``dst`` (:func:`compact_arrays`)."""
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(dst, **compact_arrays(load_episode(src), thumb))
    return dst
