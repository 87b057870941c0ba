"""``memarena probe``: how well a trained reader reads the latent through a memory interface, on held-out
recorded episodes, with and without history interventions. No simulator, no motion.

Each held-out episode is replayed through the interface as a run drives it (``write`` every frame,
``read`` every step, or at the run's decisions alone for a ``stateful`` memory such as the recurrent
state: :func:`memarena.reference.train.read_frames`; privileged state only for memories that declare
``reads_privileged``),
optionally wrapped by an intervention (``memarena.run.interventions.parse(spec).wrap(memory, key)``),
and the reader's read at every *query step* (:func:`memarena.reference.train.query_steps`: the cue is out of
view, or the ball has been seen moving) is compared with the true latent.

Reported per task: ``accuracy`` (categorical: the read class is right; continuous: the L2 error is
within the latent's ``tolerance``), ``chance`` (categorical: 1/n; continuous: the accuracy of reading
the centre of the latent's range), ``rmse`` (continuous), ``episode_accuracy`` (the read
at the last query step), ``n_episodes``, ``n_reads``.

Intervention specs are given in the episode's own times. ``cue`` as a span is resolved per episode
to the cue's span ``[start / f_c, cue_steps / f_c)`` (cue tasks; ``start`` is 0 but on a late-cue
variant, :func:`memarena.reference.train.cue_start`), so ``mask:cue`` masks exactly the evidence;
``mask:delay`` masks a span with no evidence, the empty delay between the cue and the cubes'
return (``[cue / f_c, (cue+empty) / f_c)``: an empty table).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from memarena.episode import EpisodeKey
from memarena.errors import UsageError
from memarena.reference.collect import episode_files, load_episode
from memarena.reference.latents import covers, latent_for
from memarena.reference.train import cue_phases, cue_start, cued, load, make_memory, query_steps, replay
from memarena.registry import MEMORY, SUITES


def resolve_spec(spec: str | None, ep: dict[str, Any], hz: float) -> str | None:
    """``mask:cue`` / ``mask:delay`` -> a concrete ``mask:A-Bs`` for this episode (other specs unchanged)."""
    if not spec or spec == "none":
        return None
    start, (cue, empty) = cue_start(ep), cue_phases(ep)
    out = []
    for part in spec.split("+"):
        if part.endswith(":cue"):
            part = f"{part[:-4]}:{start / hz:g}-{cue / hz:g}s"
        elif part.endswith(":delay"):
            part = f"{part[:-6]}:{cue / hz:g}-{(cue + empty) / hz:g}s"
        out.append(part)
    return "+".join(out)


@dataclass(frozen=True)
class Read:
    """One read of the latent at a memory-dependent decision of a held-out episode."""

    task: str
    episode: str  # the recording's file stem
    step: int  # control step of the read
    since_cue_s: float  # seconds since the last cue step (cue tasks; NaN otherwise)
    correct: bool
    sq_error: float  # squared L2 error (continuous latents; NaN otherwise)
    prior_correct: bool | None  # whether the range's centre would be correct (continuous latents)
    last: bool  # the episode's last query read
    pred: tuple = ()  # the latent read (flattened)
    true: tuple = ()  # the true latent (flattened)


def reads(suite: str, memory: str, data: Path | list[Path], checkpoint: Path | str | None = None,
          intervene: str | None = None, tasks: list[str] | None = None,
          memory_options: dict | None = None, steps: Callable[[dict, Any], np.ndarray] = query_steps,
          ) -> tuple[list[Read], Any, int]:
    """Every read of ``checkpoint``'s reader through ``memory`` at the frames ``steps(ep, spec)`` picks
    (default: the query steps) of the episodes under ``data``: ``(reads, loaded checkpoint, episodes found)``.
    The interface is made with the memory options the reader was trained with (the checkpoint's
    ``memory_options``); ``memory_options`` replace those it names."""
    import torch

    from memarena.checkpoints import shipped_checkpoint
    from memarena.reference.reader import featurize, predict
    from memarena.run import interventions

    torch.set_num_threads(1)
    spec_suite = SUITES.get(suite)
    MEMORY.get(memory)  # an unknown interface is a usage error with the nearest names, before any file
    path = Path(checkpoint) if checkpoint else shipped_checkpoint(suite, memory)
    if not path.exists():
        raise UsageError(f"no reader checkpoint {path}; train one with `memarena train --suite {suite} --memory {memory} "
                         f"--data DIR --output {path.name}` and pass --checkpoint")
    loaded = load(path)
    if loaded.meta["memory"] != memory:
        raise UsageError(f"{path} holds a reader for memory {loaded.meta['memory']!r}, not {memory!r}")
    # the interface as the reader was trained through it; options given replace those named
    trained = json.loads(loaded.meta.get("memory_options") or "{}")
    memory_options = {**trained, **(memory_options or {})} or None
    module = None
    if loaded.module_state is not None:
        module = make_memory(memory, memory_options).module
        try:
            module.load_state_dict(loaded.module_state)
        except RuntimeError as e:  # a learned part of another shape: the options given do not fit the weights
            raise UsageError(f"{path}'s {memory} weights were trained with memory options {trained or '{}'}; "
                             f"{memory_options} gives parts of another shape ({str(e).splitlines()[-1].strip()})") from e
        module.eval()
    files = [f for f in episode_files(data, tasks) if covers(loaded.meta["tasks"], load_episode(f)["meta"]["task"])]
    if not files:
        raise UsageError(f"no held-out episodes under {data} for {loaded.meta['tasks']}")
    hz = spec_suite.memory.control_hz
    out: list[Read] = []
    for f in files:
        ep = load_episode(f)
        task = ep["meta"]["task"]
        spec = latent_for(task)
        if intervene and (":cue" in intervene or ":delay" in intervene) and not cued(spec):
            continue  # cue / delay spans exist for cue tasks only
        mem = make_memory(memory, memory_options, module=module)
        concrete = resolve_spec(intervene, ep, hz)
        wrap = interventions.parse(concrete) if concrete else None
        key = EpisodeKey(spec_suite.name, task, int(ep["meta"]["episode_index"]), int(ep["meta"]["seed"]))
        ctxs = replay(mem, ep, spec_suite.memory, wrap=wrap, key=key)
        q = steps(ep, spec)
        q = np.asarray([i for i in q if ctxs[i] is not None], np.int64)  # a stateful memory is read at decisions only
        if wrap is not None:  # a history edit: decisions whose current frame is itself edited are not history reads
            spans = [(e.start_s, e.end_s) for e in wrap.edits if hasattr(e, "start_s")]
            q = np.asarray([i for i in q if not any(a <= float(ep["t"][i]) < b for a, b in spans)], np.int64)
        cue_end = cue_phases(ep)[0] if cued(spec) else None
        for n, i in enumerate(q):
            pred, true = predict(loaded.reader, featurize(ctxs[i]), spec.head, spec.n or None, spec), ep["latent"][i]
            step = int(ep["steps"][i])
            cont = spec.kind == "continuous"
            out.append(Read(task, f.stem, step, (step - cue_end) / hz if cue_end is not None else float("nan"),
                            bool(spec.correct(pred, true)),
                            float(np.sum((np.asarray(pred) - np.asarray(true)) ** 2)) if cont else float("nan"),
                            bool(spec.correct(np.asarray(spec.mean, np.float32), true)) if cont else None,
                            n == len(q) - 1, tuple(np.asarray(pred).reshape(-1).tolist()),
                            tuple(np.asarray(true).reshape(-1).tolist())))
    return out, loaded, len(files)


def probe(suite: str, memory: str, data: Path | list[Path], checkpoint: Path | str | None = None,
          intervene: str | None = None, tasks: list[str] | None = None, memory_options: dict | None = None) -> dict[str, Any]:
    """Latent accuracy of ``checkpoint``'s reader through ``memory`` on the episodes under ``data``."""
    found, loaded, episodes = reads(suite, memory, data, checkpoint, intervene, tasks, memory_options)
    rows = []
    for task in sorted({r.task for r in found}):
        rec = [r for r in found if r.task == task]
        spec = latent_for(task)
        prior = [r.prior_correct for r in rec if r.prior_correct is not None]
        sq = [r.sq_error for r in rec if not np.isnan(r.sq_error)]
        rows.append({"suite": suite, "task": task, "memory": memory, "intervention": intervene or "none",
                     "accuracy": float(np.mean([r.correct for r in rec])),
                     "episode_accuracy": float(np.mean([r.correct for r in rec if r.last])),
                     "chance": float(np.mean(prior)) if prior else spec.chance, "n_episodes": sum(r.last for r in rec),
                     "n_reads": len(rec), "rmse": float(np.sqrt(np.mean(sq))) if sq else float("nan"),
                     "checkpoint_sha256": loaded.sha256[:16], "config_hash": loaded.meta.get("config_hash", "")})
    return {"rows": rows, "checkpoint": str(loaded.path), "episodes": episodes}
