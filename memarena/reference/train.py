"""``memarena train``: train the reference reader (and the interface's own learned parts) on recorded episodes.

No simulator: each recorded episode (:mod:`memarena.reference.collect`) is replayed through the memory
interface as the runner drives it: ``write`` every frame, privileged state stripped unless the
memory declares ``reads_privileged``, and a ``read`` at every step (:func:`read_frames`). For a
memory whose read changes nothing, a read at step ``t`` is the same whatever was read before, so
the run's decisions (every ``n_e`` steps) are a subset of these reads. A ``stateful`` memory (the
recurrent state, which advances at each read) is read on the run's schedule only, at the
decisions. The context each read returns is the training input; the target is the task's latent
(:mod:`memarena.reference.latents`) at that step.

Learned interfaces train jointly with the reader, end to end:

* ``compression``: the compressor's tokens at a decision are recomputed with gradients from the
  same inputs the memory holds (every grid frame of the episode so far plus the current one, with
  their ages); before training, :func:`check_replay` asserts that this path gives the tokens
  ``memory.read`` gives (eval mode), so what is trained is what runs;
* ``recurrent``: the cell is unrolled over the episode's decisions, every ``n_e`` steps as a run
  makes them, each update reading what :meth:`RecurrentMemory.new_frames` gives it (the samples
  since the previous decision and the decision's own frame, with their ages), with
  :func:`memarena.policies.recurrent.tbptt_segments` (truncated BPTT over 4 decisions), checked
  against ``memory.read`` the same way. Its reads are drawn from those decisions only.

Same reader architecture, same data, same optimiser, same number of steps and the same batch
(``episodes_per_step`` episodes x ``decisions_per_episode`` decisions) for every interface: only the
interface differs.

Masked spans. A reader that never saw a gray frame misreads a history whose evidence-free part is
masked (``memarena probe --intervene mask:delay``). Every interface that reads pixels therefore
trains on the same augmented data: each episode is also replayed with ``mask_variants`` random
evidence-free spans (:func:`evidence_free_steps`; the cue tasks' frames after the cue) masked
exactly as ``mask:A-Bs`` masks them at run time (:mod:`memarena.run.interventions`), and each sampled
episode is a masked variant with probability ``mask_fraction``. The spans are drawn from ``seed``
and the episode's file name, so the data are the same for every interface. A memory that reads
ground truth (``symbolic-gt``) cannot be masked and trains on the plain episodes (the same count
of optimiser steps and decisions).

The checkpoint (``torch.save`` of a dict with tensors, strings and numbers only, loadable with
``weights_only=True``): ``state_dict`` (the interface module's weights, so ``--memory-option
checkpoint=CKPT`` loads them into compression/recurrent), ``reader`` (the reader's weights),
``reader_config``, ``memory``, ``memory_options``, ``suite``, ``tasks``, ``latents``,
``memory_config_hash``, ``data_hash`` (sha256 over the episode files' names and sizes and their
``meta``), ``train`` (the training options) and ``config_hash`` (over all of these); outside the hash,
``machine`` (the processor it was trained on, :func:`memarena.provenance.cpu`: the same data and
options give the same weights on one kind of processor) and ``train_seconds``.
"""

from __future__ import annotations

import hashlib
import json
import random
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from memarena import provenance
from memarena.checkpoints import read_reader_checkpoint
from memarena.episode import EpisodeKey, Frame
from memarena.errors import UsageError
from memarena.reference.collect import episode_files, load_episode, load_privileged
from memarena.reference.latents import LatentSpec, heads_for, latent_for
from memarena.registry import MEMORY, SUITES
from memarena.suites import MemoryConfig, memory_config_hash, stable_hash
from memarena.window import is_decision

LEARNED = ("compression", "recurrent")
READER_OPTIONS = ("dim", "layers", "heads", "readout")  # the reader's shape a training may choose (ReaderConfig)


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 300
    episodes_per_step: int = 8
    decisions_per_episode: int = 8
    lr: float = 5e-3
    weight_decay: float = 1e-4
    seed: int = 0
    threads: int = 1
    tbptt_window: int = 4
    query_fraction: float = 0.75  # share of decisions drawn from the memory-dependent steps
    mask_variants: int = 2  # masked replays per episode (random evidence-free spans)
    mask_fraction: float = 0.5  # share of sampled episodes that are a masked variant


# ---- episodes as frames ------------------------------------------------------------------------


def episode_frames(ep: dict[str, Any], privileged: bool) -> list[Frame]:
    """The recorded frames of an episode as :class:`Frame` objects (privileged only if asked)."""
    frames = []
    for i in range(len(ep["steps"])):
        frames.append(Frame(
            step=int(ep["steps"][i]), t=float(ep["t"][i]), history_image=ep["history"][i],
            current_images={"wrist": ep["wrist"][i]}, proprio=ep["proprio"][i],
            privileged=load_privileged(str(ep["privileged"][i])) if privileged else {},
        ))
    return frames


def _first_state(ep: dict[str, Any], key: str, default: int) -> int:
    """The recorded env state's ``key`` at an episode's first frame (its first env)."""
    st = json.loads(str(ep["privileged"][0])).get("state", {})
    return int(np.asarray(st.get(key, default)).reshape(-1)[0])


def cue_phases(ep: dict[str, Any]) -> tuple[int, int]:
    """``(cue, empty)``: the step a cue task's cue ends (the MIKASA envs show it from step 0; a
    late-cue variant from :func:`cue_start`), then the steps of empty table (recorded state)."""
    return _first_state(ep, "cue_steps_per_env", 1), _first_state(ep, "empty_steps_per_env", 0)


def cue_start(ep: dict[str, Any]) -> int:
    """The step a cue task's cue begins: 0, or the lead of a late-cue variant (``mikasa-late``)."""
    return _first_state(ep, "cue_start_per_env", 0)


def cued(spec: LatentSpec) -> bool:
    """Tasks whose evidence is a cue shown at the start (RememberColor, SeqOfColors, BunchOfColors)."""
    return spec.head == "colour9" or spec.kind in ("sequence", "set")


def query_steps(ep: dict[str, Any], spec: LatentSpec) -> np.ndarray:
    """Frame indices of the memory-dependent decisions, before the arm's own motion can give the answer away:

    * cued tasks (RememberColor, SeqOfColors, BunchOfColors): from the first step without the cue in
      view to one step after the cubes reappear (the executor holds still until then),
      ``cue <= step <= cue + empty + 1`` (``cue``: every cue step, all colours of a sequence);
    * intercept: the decisions at which the executor plans its interception (``2 <= step <= 5``:
      the ball has been seen moving for at least two frames).
    """
    n = len(ep["steps"])
    steps = np.asarray(ep["steps"])
    if cued(spec):
        cue, empty = cue_phases(ep)
        return np.arange(n)[(steps >= cue) & (steps <= cue + empty + 1)]
    if spec.kind == "continuous":
        return np.arange(n)[(steps >= 2) & (steps <= 5)]
    return np.arange(n)


def evidence_free_steps(ep: dict[str, Any], spec: LatentSpec) -> tuple[int, int] | None:
    """Frame indices ``[lo, hi)`` whose history frames carry no evidence of the latent, or ``None``.

    Cue tasks (RememberColor): every frame after the cue (``step >= cue``: the empty table, then the
    cubes, which all look alike whatever the cue was). Intercept: none (the ball's motion is the
    evidence all along).
    """
    if not cued(spec):
        return None
    lo = int(np.searchsorted(np.asarray(ep["steps"]), cue_phases(ep)[0]))
    n = len(ep["steps"])
    return (lo, n) if lo < n else None


def mask_spans(ep: dict[str, Any], spec: LatentSpec, count: int, seed: int, name: str) -> list[tuple[float, float]]:
    """``count`` random evidence-free spans ``(start_s, end_s)`` (half-open, episode time), drawn from
    ``seed`` and ``name`` alone: a start and an end frame uniformly inside :func:`evidence_free_steps`."""
    free = evidence_free_steps(ep, spec)
    if free is None or count < 1:
        return []
    lo, hi = free
    rng = np.random.default_rng([seed, int.from_bytes(hashlib.blake2b(name.encode(), digest_size=4).digest(), "little")])
    t = np.asarray(ep["t"], np.float64)
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    spans = []
    for _ in range(count):
        a = int(rng.integers(lo, hi))
        b = int(rng.integers(a, hi)) + 1
        spans.append((round(float(t[a]), 6), round(float(t[b - 1]) + dt / 2, 6)))
    return spans


def make_memory(name: str, options: dict[str, Any] | None = None, module: Any = None):
    cls = MEMORY.get(name)
    opts = dict(options or {})
    if module is not None:
        opts["module"] = module
    return cls(**opts)


def decision_frames(ep: dict[str, Any], config: MemoryConfig) -> np.ndarray:
    """Frame indices of a run's decisions in a recorded episode: the steps ``t % n_e == 0``, where the
    reference actor reads its memory (``n_e`` = ``config.execute_steps``; the executor follows in between)."""
    return np.flatnonzero(is_decision(np.asarray(ep["steps"]), config.execute_steps))


def read_frames(memory: Any, ep: dict[str, Any], config: MemoryConfig) -> np.ndarray:
    """Where a replay of ``ep`` reads ``memory``: every frame, or the run's decisions alone for a
    ``stateful`` memory, whose reads advance what it holds."""
    if getattr(memory, "stateful", False):
        return decision_frames(ep, config)
    return np.arange(len(ep["steps"]))


def replay(memory: Any, ep: dict[str, Any], config: MemoryConfig, wrap=None, key=None) -> list[Any]:
    """Contexts ``memory.read`` returns at the frames :func:`read_frames` picks of a recorded episode,
    ``write`` at every frame first (the runner's order); ``None`` at a frame that is not read."""
    mem = wrap.wrap(memory, key) if wrap is not None else memory
    frames = episode_frames(ep, privileged=bool(getattr(memory, "reads_privileged", False)))
    at = np.zeros(len(frames), bool)
    at[read_frames(memory, ep, config)] = True
    mem.reset(ep["meta"]["instruction"], config)
    out = []
    for f, read in zip(frames, at, strict=True):
        mem.write(f)
        out.append(mem.read(f) if read else None)
    return out


def data_hash(files: list[Path]) -> str:
    h = hashlib.sha256()
    for f in sorted(files, key=lambda p: p.name):
        h.update(f.name.encode())
        h.update(str(f.stat().st_size).encode())
    return h.hexdigest()[:16]


# ---- the training set ----------------------------------------------------------------------------


@dataclass(eq=False)
class Episode:
    task: str
    spec: LatentSpec
    label: np.ndarray  # (T,) int or (T, dim) float (normalised)
    items: list[Any]  # reader Items per frame (frames as indices into ``bank``)
    bank: np.ndarray | None = None  # (B, 64, 64, 3) uint8 unique thumbnails the items index
    thumbs: Any = None  # (T, 64, 64, 3) uint8 tensor (learned interfaces; :func:`as_input` makes the encoder's input)
    ages_t: np.ndarray | None = None  # (T,) seconds of each frame
    length: int = 0
    query: np.ndarray | None = None  # frame indices of the memory-dependent decisions
    sample: np.ndarray | None = None  # (T,) bool: the frame is a sample of the history stream (learned interfaces)
    decisions: np.ndarray | None = None  # frame indices of the run's decisions, for a stateful memory (else any frame is read)


def build_episode(ep: dict[str, Any], memory_name: str, config: MemoryConfig, memory_options=None,
                  mask: tuple[float, float] | None = None, use_current: bool = False) -> Episode:
    """The training form of a recorded episode, its history frames in ``mask`` (seconds, half-open)
    gray as :mod:`memarena.run.interventions` masks them. ``use_current``: whether the items keep the
    current cameras (a reader that does not read them, the default, never looks at them)."""
    from memarena.policies.learned import downsample
    from memarena.reference.reader import featurize
    from memarena.run import interventions

    spec = latent_for(ep["meta"]["task"])
    lab = ep["latent"]
    label = spec.normalise(lab).astype(np.float32) if spec.kind == "continuous" else lab.astype(np.int64)
    n = len(ep["steps"])
    stateful = getattr(MEMORY.get(memory_name), "stateful", False)
    decisions = decision_frames(ep, config) if stateful else None  # where a stateful memory is read
    if memory_name in LEARNED:
        import torch

        # kept as bytes, a quarter of the floats' size: as_input makes each batch's floats, the values to_tensor gives
        thumbs = torch.from_numpy(np.stack([downsample(h) for h in ep["history"]]))
        if mask is not None:
            inside = torch.from_numpy((ep["t"] >= mask[0]) & (ep["t"] < mask[1]))
            thumbs[inside] = interventions.GRAY
        cur = [featurize_current(ep, i, use_current) for i in range(n)]
        return Episode(spec.task, spec, label, cur, thumbs=thumbs, ages_t=ep["t"].astype(np.float32), length=n,
                       query=query_steps(ep, spec), sample=np.asarray(ep["steps"]) % config.stride == 0,
                       decisions=decisions)
    memory = make_memory(memory_name, memory_options)
    wrap, key = None, None
    if mask is not None:
        wrap = interventions.parse(f"mask:{mask[0]:g}-{mask[1]:g}s")
        key = EpisodeKey(str(ep["meta"].get("suite", "")), spec.task, int(ep["meta"]["episode_index"]), int(ep["meta"]["seed"]))
    items, bank, index = [], [], {}
    for c in replay(memory, ep, config, wrap=wrap, key=key):
        if c is None:  # a stateful memory is not read at this frame; training picks its decisions only
            items.append(None)
            continue
        it = featurize(c, use_current)
        idx = []
        for f in it.frames:
            k = hashlib.blake2b(f.tobytes(), digest_size=16).digest()
            if k not in index:
                index[k] = len(bank)
                bank.append(f)
            idx.append(index[k])
        it.frame_idx = np.asarray(idx, np.int64)
        it.frames = it.frames[:0].copy()  # an empty view would keep every frame of the context alive
        items.append(it)
    bank_arr = np.stack(bank) if bank else np.zeros((0, 64, 64, 3), np.uint8)
    return Episode(spec.task, spec, label, items, bank=bank_arr, length=n, query=query_steps(ep, spec), decisions=decisions)


def as_input(thumbs):
    """(N, 64, 64, 3) uint8 tensor -> the encoders' (N, 3, 64, 64) float32 in [0, 1], as
    :func:`memarena.policies.learned.to_tensor` makes it from the same frames."""
    return thumbs.permute(0, 3, 1, 2).float().div_(255.0)


def featurize_current(ep: dict[str, Any], i: int, use_current: bool = False):
    """The reader item of a learned interface's context without its tokens (proprio; the current camera
    with ``use_current``)."""
    from memarena.memory import TokenContext
    from memarena.reference.reader import featurize

    return featurize(TokenContext(current={"wrist": ep["wrist"][i]}, proprio=ep["proprio"][i], tokens=np.zeros((0, 64), np.float32)),
                     use_current)


# ---- learned interfaces: token paths with gradients -----------------------------------------------


def compression_tokens(module, requests: list[tuple[Episode, list[int]]]):
    """The compressor's tokens at frame indices ``steps`` of each ``(episode, steps)`` request, with
    gradients: ``(sum of len(steps), 64, d)`` in request order (episodes shorter than the memory's
    capacity: the history is every sample before the frame, then the frame itself). The frames of all requests go through the
    encoder in one call and all histories through the resampler in one batch, so its batch
    normalisation sees many episodes (a batch of one episode's decisions would normalise the episode,
    and what it must remember, away)."""
    import torch

    from memarena.policies.learned import time_embedding

    lasts = [max(steps) + 1 for _, steps in requests]
    feats = module.encoder(as_input(torch.cat([e.thumbs[:n] for (e, _), n in zip(requests, lasts, strict=True)]))).split(lasts)
    seqs, masks = [], []
    for (ep, steps), f in zip(requests, feats, strict=True):
        sample = ep.sample if ep.sample is not None else np.ones(ep.length, bool)
        for t in steps:
            idx = torch.from_numpy(np.append(np.flatnonzero(sample[:t]), t))
            ages = torch.from_numpy(ep.ages_t[t] - ep.ages_t[idx.numpy()])
            seqs.append((f[idx] + time_embedding(ages, module.dim)[:, None, :]).reshape(-1, module.dim))
            masks.append(torch.ones(len(idx), dtype=torch.bool))
    pad = torch.nn.utils.rnn.pad_sequence
    return module.resample(pad(seqs, batch_first=True), pad(masks, batch_first=True))


def update_inputs(ep: Episode, max_new_frames: int = 16) -> list[np.ndarray]:
    """Per decision of ``ep`` (a stateful memory's :class:`Episode`), the frame indices its state
    update reads, as :meth:`memarena.policies.recurrent.RecurrentMemory.new_frames` picks them: the
    samples after the previous decision and before this one (the newest ``max_new_frames - 1``),
    then the decision's own frame."""
    out, prev = [], -1
    for d in ep.decisions:
        pending = [j for j in range(prev + 1, d) if ep.sample[j]]
        pending = pending[-(max_new_frames - 1):] if max_new_frames > 1 else []
        out.append(np.asarray(pending + [int(d)], np.int64))
        prev = int(d)
    return out


def recurrent_states(cell, eps: list[Episode], window: int, until: int | None = None, max_new_frames: int = 16):
    """States after every decision (``Episode.decisions``) of each episode up to frame index
    ``until`` (default: every decision), ``(B, K, 16, d)``, unrolled with truncated BPTT over
    ``window`` decisions. The frames every update reads go through the encoder in one call, so its
    batch normalisation sees the frames of every episode (and no padding)."""
    import torch

    from memarena.policies.learned import time_embedding
    from memarena.policies.recurrent import tbptt_segments

    inputs = []
    for e in eps:
        ins = update_inputs(e, max_new_frames)
        inputs.append(ins if until is None else [x for x, d in zip(ins, e.decisions, strict=True) if d <= until])
    n_dec = max(len(ins) for ins in inputs)
    used = [np.unique(np.concatenate(ins)) if ins else np.zeros(0, np.int64) for ins in inputs]
    feats = cell.encoder(as_input(torch.cat([e.thumbs[torch.from_numpy(u)] for e, u in zip(eps, used, strict=True)])))
    feats = feats.split([len(u) for u in used])
    decisions = []
    for k in range(n_dec):
        m = max(len(ins[k]) if k < len(ins) else 0 for ins in inputs)
        tokens = torch.zeros(len(eps), max(m, 1), cell.n_state, cell.dim)
        mask = torch.zeros(len(eps), max(m, 1), dtype=torch.bool)
        for b, (e, ins, u, f) in enumerate(zip(eps, inputs, used, feats, strict=True)):
            if k >= len(ins):
                continue  # the episode has ended: its later states are never read
            idx = ins[k]
            ages = torch.from_numpy(e.ages_t[idx[-1]] - e.ages_t[idx])
            tokens[b, : len(idx)] = f[torch.from_numpy(np.searchsorted(u, idx))] + time_embedding(ages, cell.dim)[:, None, :]
            mask[b, : len(idx)] = True
        decisions.append((tokens, mask))
    states = [s for seg in tbptt_segments(cell, decisions, window=window, step=cell.update) for s in seg]
    return torch.stack(states, dim=1)


def check_replay(memory_name: str, module, ep_raw: dict[str, Any], config: MemoryConfig, atol: float = 1e-4) -> float:
    """Max |difference| between the training token path and ``memory.read`` on one episode; raises if > atol."""
    import torch

    was = module.training  # before the memory takes the module: it puts it in eval mode
    memory = make_memory(memory_name, module=module)
    module.eval()
    try:
        ctxs = replay(memory, ep_raw, config)
        ep = build_episode(ep_raw, memory_name, config)
        steps = list(range(ep.length))
        with torch.no_grad():
            if memory_name == "compression":
                mine = compression_tokens(module, [(ep, steps)])
                theirs = torch.from_numpy(np.stack([c.tokens for c in ctxs]))
            else:  # a stateful memory: the replay read it at the decisions only
                mine = recurrent_states(module, [ep], 4, max_new_frames=memory.max_new_frames)[0]
                theirs = torch.from_numpy(np.stack([c.state for c in ctxs if c is not None]))
        err = float((mine - theirs).abs().max())
    finally:
        module.train(was)
    if err > atol:
        raise RuntimeError(f"{memory_name}: training replay differs from memory.read by {err:.2e}")
    return err


# ---- training -----------------------------------------------------------------------------------


def _loss(outputs, eps_dec: list[tuple[Episode, int]]):
    import torch

    losses = []
    by_head: dict[str, list[int]] = {}
    for j, (e, _) in enumerate(eps_dec):
        by_head.setdefault(e.spec.head, []).append(j)
    for head, idx in by_head.items():
        out = outputs[head][idx]
        spec = eps_dec[idx[0]][0].spec
        if spec.kind == "continuous":
            target = torch.from_numpy(np.stack([eps_dec[j][0].label[eps_dec[j][1]] for j in idx]))
            losses.append(torch.nn.functional.mse_loss(out, target, reduction="sum"))
        elif spec.kind == "sequence":  # one cross-entropy per position
            target = torch.from_numpy(np.stack([eps_dec[j][0].label[eps_dec[j][1]] for j in idx]).astype(np.int64))
            logits = out.reshape(len(idx), spec.length, spec.n)
            losses.append(torch.nn.functional.cross_entropy(logits.flatten(0, 1), target.flatten(), reduction="sum"))
        elif spec.kind == "set":  # one binary decision per class: in the set or not
            target = torch.zeros(len(idx), spec.n)
            for row, j in enumerate(idx):
                target[row, torch.from_numpy(np.asarray(eps_dec[j][0].label[eps_dec[j][1]], np.int64))] = 1.0
            losses.append(torch.nn.functional.binary_cross_entropy_with_logits(out[:, : spec.n], target, reduction="sum"))
        else:
            n = torch.tensor([eps_dec[j][0].spec.n for j in idx])
            mask = torch.arange(out.shape[1])[None] >= n[:, None]
            target = torch.tensor([int(eps_dec[j][0].label[eps_dec[j][1]]) for j in idx])
            losses.append(torch.nn.functional.cross_entropy(out.masked_fill(mask, -1e9), target, reduction="sum"))
    return sum(losses) / len(eps_dec)


def resume_path(output: Path) -> Path:
    """Where :func:`train` keeps the state of a training in progress for ``output``."""
    output = Path(output)
    return output.with_name(f".{output.name}.resume")


def _save_atomic(obj: dict[str, Any], path: Path) -> None:
    """``torch.save`` through a temporary file beside ``path``: a training killed while saving leaves
    the file before (or none), never a half-written one."""
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def _rng_states(rng: np.random.Generator) -> dict[str, Any]:
    """Every random stream the training loop draws from, as plain values (loadable with weights only)."""
    import torch

    legacy = np.random.get_state(legacy=False)
    return {"rng": json.dumps(rng.bit_generator.state), "torch": torch.get_rng_state(), "python": json.dumps(random.getstate()),
            "numpy": json.dumps({**legacy, "state": {**legacy["state"], "key": legacy["state"]["key"].tolist()}})}


def _set_rng_states(rng: np.random.Generator, states: dict[str, Any]) -> None:
    import torch

    rng.bit_generator.state = json.loads(states["rng"])
    torch.set_rng_state(states["torch"])
    py = json.loads(states["python"])
    random.setstate((py[0], tuple(py[1]), py[2]))
    legacy = json.loads(states["numpy"])
    legacy["state"]["key"] = np.asarray(legacy["state"]["key"], np.uint32)
    np.random.set_state(legacy)


def check_train_args(memory_name: str, output: Path, cfg: TrainConfig) -> None:
    """What ``memarena train`` is given, before any file is read: a known memory interface, an
    ``output`` that is not a directory, every training option in its range (a usage error naming the flag)."""
    MEMORY.get(memory_name)  # an unknown interface: a usage error with the nearest names
    if Path(output).is_dir():
        raise UsageError(f"--output {output} is a directory; give the checkpoint's file name (e.g. {output}/reader.pt)")
    whole = {"steps": 1, "episodes_per_step": 1, "decisions_per_episode": 1, "threads": 1, "tbptt_window": 1,
             "mask_variants": 0, "seed": 0}
    for name, least in whole.items():
        value = getattr(cfg, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise UsageError(f"--{name.replace('_', '-')} must be a whole number >= {least}, got {value!r}")
    for name, (low, high) in {"lr": (0.0, None), "weight_decay": (None, None), "query_fraction": (0.0, 1.0),
                              "mask_fraction": (0.0, 1.0)}.items():
        value = getattr(cfg, name)
        bad = (isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value)
               or (low is not None and (value <= low if name == "lr" else value < low))
               or (high is not None and value > high))
        if bad:
            limits = "a positive number" if name == "lr" else f"a number in [{low}, {high}]" if high else "a finite number"
            raise UsageError(f"--{name.replace('_', '-')} must be {limits}, got {value!r}")


def check_recorded_on(raws: list[dict[str, Any]], files: list[Path], suite: Any) -> None:
    """Recordings train a reader for ``suite`` only where they are of its tasks, recorded at its memory
    configuration: MIKASA recordings never make a checkpoint labelled LIBERO."""
    tasks = {t.name for t in suite.card.tasks}
    want = memory_config_hash(suite.memory)
    for f, r in zip(files, raws, strict=True):
        rec = str(r["meta"].get("suite", ""))
        same_config = rec == suite.name or (rec in SUITES and memory_config_hash(SUITES.get(rec).memory) == want)
        if r["meta"]["task"] not in tasks or not same_config:
            raise UsageError(f"{f} was recorded on suite {rec!r} ({r['meta']['task']}), which is not a task of suite "
                             f"{suite.name!r} at its memory configuration; train with --suite {rec}, or record "
                             f"episodes of {suite.name!r} with `memarena collect --suite {suite.name}`")


def label_gaps(latents: dict[str, list[np.ndarray]]) -> dict[str, list[int]]:
    """Per task, the classes of its memory query that none of its episodes' latents (``{task: [latent,
    ...]}``) holds: a reader trained on them has never seen those answers and reads them as another
    (a colour of RememberColor9-Long absent from 30 episodes is read wrong at every decision, whatever
    the interface). Tasks with a continuous latent, and those that miss nothing, are left out."""
    out = {}
    for task, values in latents.items():
        spec = latent_for(task)
        if spec.kind == "continuous" or not spec.n:
            continue
        held = {int(v) for value in values for v in np.asarray(value).reshape(-1)}
        missing = [c for c in range(spec.n) if c not in held]
        if missing:
            out[task] = missing
    return out


def train(memory_name: str, data: Path | list[Path], output: Path, suite: str = "mikasa", tasks: list[str] | None = None,
          config: TrainConfig | None = None, memory_options: dict[str, Any] | None = None, log=print,
          resume: bool = True, save_every: int = 25, reader_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Trains a reader for ``memory_name`` and writes the checkpoint to ``output``; returns its metadata.

    Every ``save_every`` optimiser steps the whole training state (weights, optimiser, schedule and
    every random stream) is saved beside ``output`` (:func:`resume_path`). A training that was
    killed resumes from there when run again with the same data and options (``resume``), and
    writes the checkpoint an uninterrupted training writes; the file is removed once the
    checkpoint is written. State saved for other data or options is ignored. ``reader_options``: the
    reader's shape (:data:`READER_OPTIONS` of :class:`~memarena.reference.reader.ReaderConfig`), the
    same for every interface a comparison trains; recorded in ``reader_config`` and the config hash."""
    import torch

    from memarena.reference.reader import READOUTS, ReaderConfig, seeded_reader

    cfg = config or TrainConfig()
    output = Path(output)
    check_train_args(memory_name, output, cfg)
    torch.set_num_threads(cfg.threads)
    spec_suite = SUITES.get(suite)
    mcfg = spec_suite.memory
    files = episode_files(data, tasks)
    if not files:
        raise UsageError(f"no recorded episodes under {data}" + (f" for tasks {tasks}" if tasks else ""))
    t0 = time.perf_counter()
    metas = [{"meta": load_episode(f)["meta"]} for f in files]  # each file checked, one in memory at a time
    check_recorded_on(metas, files, spec_suite)
    task_names = sorted({m["meta"]["task"] for m in metas})
    first = load_episode(files[0])
    heads = heads_for(task_names)
    unknown = sorted(set(reader_options or {}) - set(READER_OPTIONS))
    if unknown:
        raise UsageError(f"unknown reader options {unknown}; known: {', '.join(READER_OPTIONS)}")
    rcfg = ReaderConfig(**{**(reader_options or {}),
                           "head_sizes": {h: v["size"] for h, v in heads.items()},
                           "head_kinds": {h: v["kind"] for h, v in heads.items()},
                           "proprio_dim": int(first["proprio"].shape[1])})
    if rcfg.readout not in READOUTS:
        raise UsageError(f"reader option readout must be one of {', '.join(READOUTS)}, got {rcfg.readout!r}")
    if rcfg.readout == "positions":
        rcfg = replace(rcfg, head_spaces={h: v["space"] for h, v in heads.items()},
                       head_lengths={h: v["length"] for h, v in heads.items() if v["length"]})
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    module = None
    params: list = []
    if memory_name in LEARNED:
        learned = make_memory(memory_name, memory_options)
        max_new_frames = int(getattr(learned, "max_new_frames", 16))
        module = learned.module
        module.train()
        params += list(module.parameters())
        err = check_replay(memory_name, module, first, mcfg)
        log(f"{memory_name}: training replay matches memory.read (max |diff| {err:.1e})")
    del first
    maskable = not getattr(MEMORY.get(memory_name), "reads_privileged", False)  # as the runner checks interventions
    variants: list[list[Episode]] = []  # per recorded episode: the plain replay, then its masked replays
    seen: dict[str, list[np.ndarray]] = {}
    for f in files:  # one recording in memory at a time: only its training form is kept
        r = load_episode(f)
        seen.setdefault(r["meta"]["task"], []).append(np.asarray(r["latent"][-1]))
        spans = mask_spans(r, latent_for(r["meta"]["task"]), cfg.mask_variants, cfg.seed, f.name) if maskable else []
        variants.append([build_episode(r, memory_name, mcfg, memory_options, mask=m, use_current=rcfg.use_current)
                         for m in [None, *spans]])
    n_masked = sum(len(v) - 1 for v in variants)
    for task, missing in label_gaps(seen).items():
        log(f"{memory_name}: warning: {task}: {latent_for(task).name} {', '.join(map(str, missing))} never appears in "
            f"its {len(seen[task])} recorded episodes, so the reader cannot learn to read it; record the seeds that "
            f"show it with `memarena collect --cover N` (docs/reference.md)")
    if any(it is not None and it.sym_ids is not None for it in variants[0][0].items):
        rcfg = replace(rcfg, symbolic_elements=True)  # a symbolic store's integer lists as classes
    reader = seeded_reader(rcfg, cfg.seed)  # seeded on its own: made here or earlier, the same weights
    params = list(reader.parameters()) + params
    log(f"{memory_name}: {len(variants)} episodes ({', '.join(task_names)}) and {n_masked} masked replays "
        f"built in {time.perf_counter() - t0:.1f}s")
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.steps, pct_start=0.1)
    rng = np.random.default_rng(cfg.seed)
    meta = {
        "memory": memory_name, "memory_options": json.dumps(memory_options or {}, sort_keys=True), "suite": suite,
        "tasks": task_names, "latents": json.dumps({t: latent_for(t).as_dict() for t in task_names}, sort_keys=True),
        "reader_config": json.dumps(rcfg.as_dict(), sort_keys=True), "memory_config_hash": memory_config_hash(mcfg),
        "data_hash": data_hash(files), "episodes": len(files), "train": json.dumps(asdict(cfg), sort_keys=True),
    }
    meta["config_hash"] = stable_hash({k: meta[k] for k in ("memory", "memory_options", "suite", "tasks", "latents",
                                                             "reader_config", "memory_config_hash", "data_hash", "train")})
    # outside the hash: the same data and options give the same weights on one kind of processor only
    meta["machine"] = provenance.cpu()
    state_path, start, spent = resume_path(output), 0, 0.0
    if resume and state_path.exists():
        try:
            state = torch.load(state_path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - a state file cut short by a full disk: start afresh
            log(f"{memory_name}: ignoring {state_path}: it cannot be read ({type(exc).__name__})")
            state = None
        if state is None:
            pass
        elif not isinstance(state, dict) or state.get("config_hash") != meta["config_hash"]:
            log(f"{memory_name}: ignoring {state_path}: it was saved for other data or options")
        else:
            reader.load_state_dict(state["reader"])
            if module is not None:
                module.load_state_dict(state["state_dict"])
            opt.load_state_dict(state["optimizer"])
            sched.load_state_dict(state["schedule"])
            _set_rng_states(rng, state["random"])
            start, spent = int(state["step"]), float(state["seconds"])
            log(f"{memory_name}: resuming at step {start}/{cfg.steps} from {state_path}")
    reader.train()
    t1 = time.perf_counter()
    for step in range(start, cfg.steps):
        chosen = []
        for i in rng.choice(len(variants), size=min(cfg.episodes_per_step, len(variants)), replace=False):
            v = variants[i]
            masked = len(v) > 1 and rng.random() < cfg.mask_fraction
            chosen.append(v[1 + int(rng.integers(len(v) - 1))] if masked else v[0])
        batch: list[tuple[Episode, int]] = []
        for e in chosen:  # decisions: mostly memory-dependent ones (query_steps), the rest anywhere
            if e.decisions is not None:  # a stateful memory exists at the run's decisions only
                k = min(cfg.decisions_per_episode, len(e.decisions))
                q = np.intersect1d(e.query, e.decisions) if e.query is not None else e.decisions
                q = q if len(q) else e.decisions
                picks = [int(rng.choice(q)) if rng.random() < cfg.query_fraction else int(rng.choice(e.decisions))
                         for _ in range(k)]
            else:
                k = min(cfg.decisions_per_episode, e.length)
                q = e.query if e.query is not None and len(e.query) else np.arange(e.length)
                picks = [int(rng.choice(q)) if rng.random() < cfg.query_fraction else int(rng.integers(e.length)) for _ in range(k)]
            batch += [(e, t) for t in sorted(set(picks))]
        tokens = None
        if memory_name == "compression":  # batch is grouped by episode, in chosen's order
            tokens = list(compression_tokens(module, [(e, [t for ee, t in batch if ee is e]) for e in chosen]))
        elif memory_name == "recurrent":
            states = recurrent_states(module, chosen, cfg.tbptt_window, until=max(t for _, t in batch),
                                      max_new_frames=max_new_frames)
            pos = {id(e): i for i, e in enumerate(chosen)}
            tokens = [states[pos[id(e)], int(np.searchsorted(e.decisions, t))] for e, t in batch]
        items = [e.items[t] for e, t in batch]
        frame_feats = None
        if memory_name not in LEARNED:
            sizes = [len(e.bank) for e in chosen]  # one encoder call: batch normalisation sees many episodes
            bank = dict(zip(map(id, chosen), reader.encode_frames(np.concatenate([e.bank for e in chosen])).split(sizes), strict=True))
            frame_feats = [bank[id(e)][e.items[t].frame_idx] for e, t in batch]
        out = reader(items, tokens, frame_feats)
        loss = _loss(out, batch)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        if step % 50 == 0 or step == cfg.steps - 1:
            log(f"{memory_name}: step {step}/{cfg.steps} loss {float(loss.detach()):.3f} ({time.perf_counter() - t1:.0f}s)")
        if save_every and (step + 1) % save_every == 0 and step + 1 < cfg.steps:
            _save_atomic({
                "config_hash": meta["config_hash"], "step": step + 1, "seconds": spent + time.perf_counter() - t0,
                "reader": reader.state_dict(), "state_dict": module.state_dict() if module is not None else {},
                "optimizer": opt.state_dict(), "schedule": sched.state_dict(), "random": _rng_states(rng)}, state_path)
    reader.eval()
    meta["train_seconds"] = round(spent + time.perf_counter() - t0, 1)  # over every resumed part
    ckpt = dict(meta)
    ckpt["reader"] = {k: v.detach().clone() for k, v in reader.state_dict().items()}
    if module is not None:
        module.eval()
        ckpt["state_dict"] = {k: v.detach().clone() for k, v in module.state_dict().items()}
    output = Path(output)
    _save_atomic(ckpt, output)
    state_path.unlink(missing_ok=True)
    log(f"{memory_name}: wrote {output} ({output.stat().st_size / 1e6:.2f} MB, config {meta['config_hash']})")
    return meta


# ---- loading --------------------------------------------------------------------------------------


@dataclass
class Loaded:
    reader: Any
    meta: dict[str, Any]
    module_state: dict[str, Any] | None
    sha256: str
    path: Path

    def latent(self, task: str) -> LatentSpec:
        return latent_for(task)


def load(path: Path | str) -> Loaded:
    from memarena.reference.reader import Reader, ReaderConfig

    path = Path(path)
    raw, sha = read_reader_checkpoint(path)
    try:
        rcfg = ReaderConfig(**json.loads(raw["reader_config"]))
        reader = Reader(rcfg)
        reader.load_state_dict(raw["reader"])
    except (TypeError, ValueError, KeyError, RuntimeError) as exc:  # a config or weights of another reader
        first = (str(exc).strip().splitlines() or [""])[0][:200]
        raise UsageError(f"{path}: its reader does not fit this version of the reader ({type(exc).__name__}: "
                         f"{first}); train it again with `memarena train`") from None
    reader.eval()
    meta = {k: v for k, v in raw.items() if k not in ("reader", "state_dict")}
    return Loaded(reader, meta, raw.get("state_dict"), sha, path)
