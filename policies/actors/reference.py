"""``--actor reference``: the reference memory reader plus a skill executor (paper: history reaches the
action only through a sub-task).

At every decision — every ``n_e`` control steps, the card's ``execute_steps`` — the **reader**
(:mod:`memarena.reference.reader`, trained by ``memarena train``) reads the task's latent (:mod:`memarena.reference.latents`: the cue colour, the cup, the ball's initial
velocity) from the memory context, and the **executor** — the suite's oracle motion
(:class:`memarena.policies.actors.oracle_mikasa.MikasaOracle`, reused as is) — carries out the
sub-task "touch cube k" / "intercept a ball launched with velocity v" from privileged *motion* state,
closed-loop: between decisions the runner asks :meth:`ReferenceActor.follow` for one action per step
from the newest frame, with the latent of the last read (the paper's chunked protocol; the memory is
read only at decisions). The actor reads no camera itself (:meth:`ReferenceActor.render_demand`).

The actor declares ``reads_privileged = True`` because the executor needs motion state (TCP pose,
object poses). It never hands the true latent to the executor: :func:`executor_view` builds the
executor's privileged mapping from a whitelist of motion keys and the *read* latent, so every key of
:data:`memarena.reference.latents.ANSWER_KEYS` is either absent or rewritten from the prediction:

* touch (RememberColor): ``tcp_pose``; ``state.initial_poses`` (every cube's announced position);
  ``state.masks`` = one-hot of the read colour; ``state.obj_to_goal_pos`` = (pose of the *read* cube)
  − TCP, only while that cube is on the table and the answer phase has begun (step ≥ cue + empty
  steps, when every cube appears); ``oracle_info`` = the read colour. Not passed: the true
  ``oracle_info``/``masks``/``obj_to_goal_pos``, ``task_cue``, other actors' poses (during the cue
  phase they would show which cube sits in the centre). Before the answer phase the executor holds
  still: the env scores a touch of the cue cube while it is shown, which on the ``-Long`` ids (cue
  10–100 steps, no no-op wrapper) would solve the task from the current frame, with no memory.
* colours (SeqOfColors, BunchOfColors): ``tcp_pose``; ``state.initial_poses``; the button's geometry
  and press state (``button_xy``, ``button_top_z``, ``button_pressed``, ``pending_press``,
  ``press_start_tcp_z``); ``state.touched_cubes`` (which cubes the arm has touched: what happened, not
  the answer). The next target is computed as the env computes it, from the *read* colours: the first
  read colour not yet touched (SeqOfColors in the read order, BunchOfColors lowest index first), then
  the button once every read colour is touched (``button_pressable`` = that belief).
  ``obj_to_goal_pos`` = that target's touch point − TCP; zero before the answer phase. Not passed:
  the true ``oracle_info``, ``obj_to_goal_pos``, ``next_target_mask``, ``button_pressable``.
* intercept: ``tcp_pose``; the poses of ``ball`` and ``goal_region``; ``velocities.ball`` = the read
  initial velocity while the executor plans its interception (re-planned at each of its first
  ``plan_steps`` reads, then frozen), afterwards the ball's velocity differentiated from its
  present positions (motion state, not memory); ``oracle_info`` = the read velocity.

``tests/test_reference.py`` checks that the executor's actions do not change when the answer keys
of the input frame change, and that they follow the predicted latent when it differs from the true one.

Options: ``checkpoint`` (a path, or the name of a shipped one; default: the shipped checkpoint for
the suite and ``memory``), ``memory`` (the interface the checkpoint was trained for). In a run both
are decided at planning (:meth:`ReferenceActor.option_defaults`): the reader trained through the
run's memory interface; a memory with no such reader (a registered one) is refused with the command
that trains one, unless ``checkpoint`` or ``memory`` names the reader, and a reader trained through
another interface is announced before the run starts. Built outside a run (a server) with neither,
the actor picks by the context type at the first decision: video -> native, frameset -> retrieval,
tokens -> compression, state -> recurrent, symbolic -> symbolic-gt (``memory=current`` for the
floor). ``latent`` (``"read"``, default; ``"true"`` hands the executor the true latent through the same
view: the ceiling of this executor, no reader involved), ``plan_steps`` (5: the reads, one per
decision, that re-plan the interception), ``streaming`` (true: each history frame is encoded once per
episode and its features reused at later decisions, :mod:`memarena.reference.streaming`; the same
latents as ``false``, which re-encodes the whole context at every decision).
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from memarena.policies.actors.oracle_mikasa import MikasaOracle, answer_step

from memarena.actor import ActorBase
from memarena.checkpoints import (SHIPPED_MEMORIES, has_shipped_readers, read_checkpoint, resolve_checkpoint,
                                  shipped_checkpoint)
from memarena.demand import RENDER_NONE, RenderRequest, cameras
from memarena.episode import ActionSpec, EpisodeKey, Frame
from memarena.errors import TaskNotCovered, UsageError
from memarena.memory import MemoryContext
from memarena.reference.latents import LatentSpec, covers, family_of, latent_for
from memarena.registry import MEMORY
from memarena.suites import memory_config_hash

KIND_TO_MEMORY = {"video": "native", "frameset": "retrieval", "tokens": "compression", "state": "recurrent",
                  "symbolic": "symbolic-gt"}
def _first(v: Any) -> Any:
    a = np.asarray(v)
    return a.reshape(-1)[0] if a.size else a


def executor_view(privileged: Mapping[str, Any], latent: np.ndarray, spec: LatentSpec, velocity: np.ndarray | None = None,
                  ) -> dict[str, Any]:
    """The executor's privileged mapping: motion keys from ``privileged`` and the latent ``latent``.

    Built from a whitelist: nothing of ``privileged`` reaches the result unless named here.
    ``velocity`` (intercept) is the ball velocity the executor should use.
    """
    fam = family_of(spec.task)
    tcp = np.asarray(privileged["tcp_pose"], np.float64)
    out: dict[str, Any] = {"tcp_pose": tcp.copy(), "elapsed_steps": int(privileged.get("elapsed_steps", 0))}
    state = privileged.get("state", {}) or {}
    answering = out["elapsed_steps"] >= answer_step(state)
    if fam == "touch":
        k = int(np.asarray(latent).reshape(-1)[0])
        initial = {str(i): np.asarray(p, np.float64).copy() for i, p in dict(state.get("initial_poses", {}) or {}).items()}
        new_state: dict[str, Any] = {
            "initial_poses": initial,
            "masks": {i: np.asarray([int(i) == k]) for i in initial},
        }
        cube = (privileged.get("actors", {}) or {}).get(f"cube_{k}")
        if cube is not None:
            p = np.asarray(cube, np.float64)[:3]
            if p[2] < 0.5 and answering:  # on the table (hidden cubes sit at z = 1000)
                new_state["obj_to_goal_pos"] = p - tcp[:3]
        if not answering:
            new_state["masks"] = {}  # hold still: nothing to touch yet
        out["state"] = new_state
        out["oracle_info"] = np.asarray(k)
    elif fam == "colors":
        out["state"] = _colours_view(state, privileged.get("actors", {}) or {}, np.asarray(latent).reshape(-1), spec,
                                     tcp, answering)
        out["oracle_info"] = np.asarray(latent).reshape(-1).copy()
    elif fam == "intercept":
        actors = privileged.get("actors", {}) or {}
        out["actors"] = {"ball": np.asarray(actors["ball"], np.float64).copy(),
                         "goal_region": np.asarray(actors["goal_region"], np.float64).copy()}
        v = np.zeros(3)
        v[:2] = np.asarray(velocity if velocity is not None else latent, np.float64).reshape(-1)[:2]
        out["velocities"] = {"ball": v}
        out["oracle_info"] = np.asarray(latent, np.float64).reshape(-1).copy()
    else:
        raise UsageError(f"no skill executor for {spec.task!r}")
    return out


TOUCH_ABOVE_M = 0.025  # SeqOf/BunchOfColors: a cube's touch point, CUBE_HALFSIZE + 0.005 above its centre
_BUTTON_KEYS = ("button_xy", "button_top_z", "button_pressed", "pending_press", "press_start_tcp_z")


def _colours_view(state: Mapping[str, Any], actors: Mapping[str, Any], read: np.ndarray, spec: LatentSpec,
                  tcp: np.ndarray, answering: bool) -> dict[str, Any]:
    """The colour family's executor state from the read colours (see the module docstring). In the
    answer phase every cube is on the table, so their present poses say nothing of the answer."""
    initial = {str(i): np.asarray(p, np.float64).reshape(-1)[:3].copy()
               for i, p in dict(state.get("initial_poses", {}) or {}).items()}
    out: dict[str, Any] = {"initial_poses": initial}
    for name in _BUTTON_KEYS:
        if name in state:
            out[name] = np.asarray(state[name]).copy()
    touched = np.asarray(state.get("touched_cubes", np.zeros(0, bool)), bool).reshape(-1)
    out["touched_cubes"] = touched.copy()
    order = [int(c) for c in (read if spec.kind == "sequence" else np.sort(read))]
    pending = [c for c in order if not (c < len(touched) and touched[c])]
    out["obj_to_goal_pos"] = np.zeros(3)
    out["button_pressable"] = np.asarray(answering and not pending)
    if not answering:
        return out
    if pending and str(pending[0]) in initial:
        cube = actors.get(f"cube_{pending[0]}")
        at = np.asarray(cube, np.float64)[:3] if cube is not None else initial[str(pending[0])]
        if at[2] > 0.5:  # not on the table (yet): its announced position
            at = initial[str(pending[0])]
        out["obj_to_goal_pos"] = at + np.array([0.0, 0.0, TOUCH_ABOVE_M]) - tcp[:3]
    elif not pending and "button_xy" in state and not bool(_first(state.get("button_pressed", False))):
        xy = np.asarray(state["button_xy"], np.float64).reshape(-1)[:2]
        top = float(_first(state.get("button_top_z", 0.058)))
        out["obj_to_goal_pos"] = np.array([xy[0], xy[1], top + 0.005]) - tcp[:3]
    return out


class SkillExecutor:
    """The oracle's motion parameterised by a latent (see the module docstring)."""

    def __init__(self, suite: Any, plan_steps: int = 5):
        self.oracle = MikasaOracle(suite)
        self.plan_steps = int(plan_steps)

    def reset(self, key: EpisodeKey, instruction: str, action_spec: ActionSpec) -> None:
        self.oracle.reset(key, instruction, action_spec)
        self.spec = latent_for(key.task)
        self.family = family_of(key.task)
        self._prev: tuple[int, np.ndarray] | None = None
        self._decisions = 0  # actions so far
        self._reads = 0  # latents read so far

    def act(self, privileged: Mapping[str, Any], latent: np.ndarray, new_read: bool = True) -> np.ndarray:
        """One action from ``privileged`` motion state and ``latent``; ``new_read``: the latent was just read."""
        velocity = None
        if new_read:
            self._reads += 1
        if self.family == "intercept":
            ball = np.asarray(privileged["actors"]["ball"], np.float64)[:2]
            step = int(privileged.get("elapsed_steps", self._decisions))
            if self.oracle._phase == "approach":
                velocity = np.asarray(latent, np.float64).reshape(-1)[:2]
                if new_read and self._reads <= self.plan_steps:
                    self.oracle._wait = None  # re-plan the interception point with the latest read
            elif self._prev is not None and step > self._prev[0]:
                velocity = (ball - self._prev[1]) * 20.0 / (step - self._prev[0])
            else:
                velocity = np.asarray(latent, np.float64).reshape(-1)[:2]
            self._prev = (step, ball)
        view = executor_view(privileged, latent, self.spec, velocity)
        self._decisions += 1
        return self.oracle.act(None, Frame(step=0, t=0.0, history_image=np.zeros((1, 1, 3), np.uint8), privileged=view))


class ReferenceActor(ActorBase):
    """Reader + skill executor; ``latent="true"`` gives the executor's ceiling (no reader)."""

    name = "reference"
    reads_privileged = True

    def __init__(self, suite: Any, checkpoint: str | None = None, memory: str | None = None, latent: str = "read",
                 plan_steps: int = 5, streaming: bool = True, **options: Any):
        super().__init__(suite, **options)
        if options:
            raise UsageError(f"reference actor: unknown options {sorted(options)}; known: checkpoint, memory, latent, "
                             "plan_steps, streaming")
        if latent is True:  # `--actor-option latent=true` arrives as a YAML boolean
            latent = "true"
        if latent not in ("read", "true"):
            raise UsageError(f"reference actor: latent must be 'read' or 'true', got {latent!r}")
        self.mode, self.memory_name, self.checkpoint = latent, memory, checkpoint
        self.streaming = str(streaming).lower() not in ("false", "0", "no")
        self.stream = None
        self.executor = SkillExecutor(suite, plan_steps)
        self.loaded = None
        self.checkpoint_sha256 = ""
        self.last_latent: np.ndarray | None = None
        if self.mode == "read" and (checkpoint or memory):
            self._load(checkpoint, memory)

    def _load(self, checkpoint: str | None, memory: str | None) -> None:
        path = _existing_checkpoint(self.suite.name, checkpoint, memory)
        self.loaded = _shared_load(path)
        self.checkpoint_sha256 = self.loaded.sha256
        if self.streaming:
            from memarena.reference.streaming import StreamingReader

            self.stream = StreamingReader(self.loaded.reader)
        if self.loaded.meta.get("memory_config_hash") != memory_config_hash(self.suite.memory):
            raise UsageError(f"reference actor: {path} was trained for another memory configuration "
                             f"({self.loaded.meta.get('memory_config_hash')}, suite has {memory_config_hash(self.suite.memory)})")
        if memory and self.loaded.meta.get("memory") != memory:
            raise UsageError(f"reference actor: {path} was trained for memory {self.loaded.meta.get('memory')!r}, not {memory!r}")

    @classmethod
    def option_defaults(cls, suite: Any, policy: str, actor_options: dict) -> dict[str, Any]:
        """The reader trained for the run's memory interface, where one is shipped for the suite
        (``--policy current`` reads with the current-frame reader, not the native one its video
        context would pick); a memory without one is refused (:func:`no_reader_for`) unless the
        options name a reader, and a reader trained through another interface is announced
        (``notices``); and a learned interface (compression, recurrent), trained jointly with
        its reader, gets its weights from the reader's checkpoint (the file holds both), so
        ``--policy compression`` needs no ``--memory-option checkpoint=``. Shipped checkpoints are
        named by file name, which any installation resolves, so the configuration hash does not
        depend on where memarena lives."""
        from memarena.reference.train import LEARNED

        if str(actor_options.get("latent", "read")) != "read":
            return {}
        out: dict[str, Any] = {}
        given, chosen = actor_options.get("checkpoint"), actor_options.get("memory")
        if not given and not has_shipped_readers(suite.name):
            raise UsageError(f"reference actor: no reader is shipped for suite {suite.name!r}; train one "
                             f"(`memarena collect --suite {suite.name} ...` then `memarena train --suite {suite.name} "
                             "...`, docs/reference.md) and pass --actor-option checkpoint=PATH, or run the "
                             "executor's ceiling with --actor-option latent=true")
        if not given and not chosen:
            if not shipped_checkpoint(suite.name, policy).exists():
                raise UsageError(no_reader_for(suite.name, policy))
            out["actor_options"] = {"memory": policy}
        path = resolve_checkpoint(given) if given else shipped_checkpoint(suite.name, str(chosen or policy))
        if not path.exists():  # named at planning by covered_tasks, with the command that trains it
            return out
        trained = str(read_checkpoint(path)[0].get("memory", "")) if given else str(chosen or policy)
        if policy in LEARNED and trained == policy:
            out["memory_options"] = {"checkpoint": str(given) if given else path.name}
        notices = []
        if trained != policy:
            notices.append(f"reference actor: memory {policy!r} is read by {path.name}, a reader trained through "
                           f"{trained!r}, not {policy!r} (`{train_command(suite.name, policy)}` trains its own)")
        by_base = read_by_base(suite, tuple(read_checkpoint(path)[0].get("tasks", ())))
        if by_base:  # a late cue: no recording the reader learned from had one
            notices.append(f"reference actor: {path.name} reads {', '.join(by_base)} with the reader of the base task; "
                           "it was trained on cues that start at step 0")
        if notices:
            out["notices"] = tuple(notices)
        return out

    @classmethod
    def covered_tasks(cls, suite: Any, actor_options: Mapping[str, Any]) -> tuple[str, tuple[str, ...]] | None:
        """The tasks the run's reader reads (its checkpoint's ``tasks``, then the suite's tasks whose
        base task is one of them: :func:`memarena.reference.latents.covers`), as ``(name of the
        checkpoint, tasks)``; None where the run reads no checkpoint it names (the true latent, or a
        reader chosen at the first decision). A missing file is a usage error here, at planning, before
        the run directory is written."""
        if str(actor_options.get("latent", "read")) != "read" or not (actor_options.get("checkpoint") or actor_options.get("memory")):
            return None
        path = _existing_checkpoint(suite.name, actor_options.get("checkpoint"), actor_options.get("memory"))
        trained = tuple(read_checkpoint(path)[0].get("tasks", ()))
        return path.name, trained + read_by_base(suite, trained)

    def check_task(self, task: str) -> None:
        """Raises :class:`TaskNotCovered` where the loaded reader does not read ``task`` (neither it nor its
        base task is one it was trained on)."""
        if self.loaded is not None and not covers(self.loaded.meta["tasks"], task):
            raise TaskNotCovered(f"reference actor: checkpoint {self.loaded.path.name} has no reader for {task!r} "
                                 f"(trained on {', '.join(self.loaded.meta['tasks'])})")

    def reset(self, key: EpisodeKey, instruction: str, action_spec: ActionSpec) -> None:
        super().reset(key, instruction, action_spec)
        self.spec = latent_for(key.task)
        self.check_task(key.task)
        self.executor.reset(key, instruction, action_spec)
        if self.stream is not None:
            self.stream.reset()
        self._answer: tuple | None = None  # the last answer-phase read
        self._answer_reads = self._answer_changes = 0

    def _count_answer(self, privileged: Mapping[str, Any], latent: np.ndarray, new_read: bool) -> None:
        """Follows the answer the executor acts on once the answer phase has begun (a discrete latent
        only). The read in force when the phase begins is the first answer, even if it was made at a
        decision before it; every later read is another, and one that differs from the answer before it
        is a changed answer: the executor turning to another target."""
        state = privileged.get("state", {}) or {}
        if self.spec.kind == "continuous" or int(privileged.get("elapsed_steps", 0)) < answer_step(state):
            return
        if not new_read and self._answer is not None:
            return  # between decisions the answer in force is the last one counted
        value = tuple(np.asarray(latent).reshape(-1).tolist())
        self._answer_reads += 1
        self._answer_changes += int(self._answer is not None and value != self._answer)
        self._answer = value

    def episode_info(self) -> dict[str, int]:
        """``answer_reads`` (the reads the executor acted on in the answer phase: the one in force when it
        began, then one per decision) and ``answer_changes`` (how often the answer changed between
        them). An episode that succeeds with no change succeeded on its first answer: on the ``-Long``
        ids, where a wrong touch does not end the episode, this is the score that retries cannot raise.
        Empty for a continuous latent (Intercept)."""
        if self.spec.kind == "continuous":
            return {}
        return {"answer_reads": self._answer_reads, "answer_changes": self._answer_changes}

    def _read(self, context: MemoryContext) -> Any:
        """``context`` as the reader reads it (a :class:`memarena.reference.streaming.Read`), the
        reader loaded first where it was left to the first decision."""
        from memarena.reference.reader import featurize
        from memarena.reference.streaming import Read

        if self.loaded is None:
            self._load(None, self.memory_name or KIND_TO_MEMORY.get(context.kind, "native"))
            self.check_task(self.key.task)
        return self.stream.prepare(context) if self.stream is not None else Read(featurize(context))

    def _ask(self) -> tuple[str, int | None, LatentSpec]:
        return self.spec.head, self.spec.n or None, self.spec

    def read_latent(self, context: MemoryContext) -> np.ndarray:
        """The latent the reader reads from ``context`` (never from privileged state)."""
        head, n, spec = self._ask()
        return spec.decode(self._read(context).logits(self.loaded.reader)[head].numpy(), n)

    @classmethod
    def act_batch(cls, actors: Sequence[ReferenceActor], contexts: Sequence[MemoryContext],
                  frames: Sequence[Frame]) -> list[np.ndarray | Exception]:
        """``[a.act(c, f) for a, c, f in zip(actors, contexts, frames)]`` with one forward of the reader
        over the batch (``memarena serve --max-batch-size``): each actor keeps its own episode (its
        stream's cached frames, its executor), and each answer is exactly the one ``act`` gives
        (:func:`memarena.reference.streaming.read_batch`). An entry is the exception of a decision
        that failed, so one episode's failure is not its batch mates'."""
        from memarena.reference.streaming import read_batch

        answers: list[np.ndarray | Exception | None] = [None] * len(actors)
        latents: dict[int, np.ndarray] = {}
        reads: dict[int, Any] = {}
        for i, (actor, context, frame) in enumerate(zip(actors, contexts, frames, strict=True)):
            try:
                privileged = actor._privileged(frame)
                if actor.mode == "true":
                    latents[i] = actor.spec.value(privileged)
                else:
                    reads[i] = actor._read(context)
            except Exception as exc:  # noqa: BLE001 - this decision's error, not the batch's
                answers[i] = exc
        by_reader: dict[int, list[int]] = {}
        for i in reads:  # actors reading the same checkpoint share its reader (one per process)
            by_reader.setdefault(id(actors[i].loaded.reader), []).append(i)
        for idx in by_reader.values():
            try:
                read = read_batch(actors[idx[0]].loaded.reader, [reads[i] for i in idx], [actors[i]._ask() for i in idx])
            except Exception as exc:  # noqa: BLE001
                for i in idx:
                    answers[i] = exc
                continue
            latents.update(zip(idx, read, strict=True))
        for i in sorted(latents):
            try:
                answers[i] = actors[i]._act_on(latents[i], frames[i])
            except Exception as exc:  # noqa: BLE001
                answers[i] = exc
        return answers  # type: ignore[return-value]

    def render_demand(self, decision: bool) -> RenderRequest:
        """No camera: the reader reads the memory context, the executor motion state. A reader trained
        with ``use_current`` reads the context's current cameras at decisions."""
        use_current = self.loaded is None or bool(getattr(self.loaded.reader.config, "use_current", False))
        if decision and self.mode == "read" and use_current:
            return cameras(*self.suite.memory.current_cameras)
        return RENDER_NONE

    @staticmethod
    def _privileged(frame: Frame) -> Mapping[str, Any]:
        if not frame.privileged:
            raise UsageError("the reference actor's executor needs privileged motion state (reads_privileged=True)")
        return frame.privileged

    def _act_on(self, latent: np.ndarray, frame: Frame) -> np.ndarray:
        """The executor's action for a decision whose latent is ``latent``."""
        self.last_latent = latent
        self._count_answer(frame.privileged, latent, new_read=True)
        return self.executor.act(frame.privileged, latent)

    def act(self, context: MemoryContext, frame: Frame) -> np.ndarray:
        p = self._privileged(frame)
        return self._act_on(self.spec.value(p) if self.mode == "true" else self.read_latent(context), frame)

    def follow(self, frame: Frame) -> np.ndarray:
        """Between decisions: the executor's next action from the newest frame and the last read latent."""
        # the ceiling (latent="true") also takes its latent at decisions only, as the reader does
        self._count_answer(frame.privileged, self.last_latent, new_read=False)
        return self.executor.act(frame.privileged, self.last_latent, new_read=False)


def read_by_base(suite: Any, trained: tuple[str, ...]) -> tuple[str, ...]:
    """The suite's tasks a reader trained on ``trained`` reads through their base task alone
    (:func:`memarena.reference.latents.covers`): ``mikasa-late``'s, for the ``mikasa-long`` readers."""
    return tuple(t.name for t in suite.card.tasks if t.name not in trained and covers(trained, t.name))


def train_command(suite: str, policy: str) -> str:
    """The command that trains a reader of ``suite`` through memory ``policy`` (with the ``--plugin``
    that registered it) into ``<policy>.pt``."""
    plugin = MEMORY.plugin(policy)
    flag = f" --plugin {plugin}" if plugin else ""
    return f"memarena train --suite {suite} --memory {policy}{flag} --output {policy}.pt"


def no_reader_for(suite: str, policy: str) -> str:
    """Why a run of ``policy`` with the suite's shipped readers is refused, with the commands that
    train its own reader, or the option that reads it with a shipped one of the same context type."""
    shipped = [m for m in SHIPPED_MEMORIES if shipped_checkpoint(suite, m).exists()]
    alike = KIND_TO_MEMORY.get(str(getattr(MEMORY.get(policy), "context_kind", "") or ""))
    other = (f"; or read it with the reader trained through {alike!r} (same context type): --actor-option memory={alike}"
             if alike in shipped else "; or read it with a shipped reader: --actor-option memory=NAME")
    return (f"reference actor: no reader of suite {suite!r} is trained through memory {policy!r} (shipped: "
            f"{', '.join(shipped)}). Train one: `{train_command(suite, policy)}`, then run with --actor-option "
            f"checkpoint={policy}.pt{other}")


_LOADED: dict[tuple[str, str], Any] = {}
_LOADED_LOCK = threading.Lock()


def _shared_load(path: Path) -> Any:
    """The loaded reader of checkpoint ``path``, one per file version and process: the actors of a
    server's connections read with one model (its weights never change once loaded)."""
    from memarena.checkpoints import read_checkpoint
    from memarena.reference.train import load

    key = (str(Path(path).resolve()), read_checkpoint(path)[1])
    with _LOADED_LOCK:
        if key not in _LOADED:
            _LOADED[key] = load(path)
        return _LOADED[key]


def _checkpoint_path(suite: str, checkpoint: str | None, memory: str | None) -> Path:
    """The reader checkpoint a run reads: the one given, else the suite's shipped one for ``memory``."""
    return resolve_checkpoint(checkpoint) if checkpoint else shipped_checkpoint(suite, memory or "native")


def _existing_checkpoint(suite: str, checkpoint: str | None, memory: str | None) -> Path:
    """:func:`_checkpoint_path`, which must exist (a usage error naming the command that makes it)."""
    path = _checkpoint_path(suite, checkpoint, memory)
    if not path.exists():
        raise UsageError(f"reference actor: no checkpoint {path}; train one with `memarena train --suite {suite} --memory "
                         f"{memory or 'native'} --data DIR --output {path}` (docs/reference.md)")
    return path
