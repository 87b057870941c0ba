"""Where episodes run: in this process, in a pool of spawned worker processes, or on Ray actors.

Every backend runs the same episode function (:meth:`memarena.runner.EpisodeWorker.run`) and each
worker owns one simulator for its lifetime, created lazily inside the worker (GL/Vulkan contexts
never cross a fork: local workers are *spawned*). Backends yield :class:`Event`s: one ``row`` event
per written row, and a ``died`` event whenever a worker died mid-episode.

Worker deaths. A local worker process or a Ray actor that dies (SIGKILL, the OOM killer, a
segfaulting simulator, a lost node) is replaced by a fresh one and its episode is run again, up to
``RunConfig.retries`` times (default 2, so 3 attempts); after that the episode is written as an
``error`` row with ``termination_reason="worker_died"`` and a ``failure_reason`` that lists every
attempt's exit cause. If the dead worker had already written the episode's row, the row stands and
nothing re-runs.

Hung episodes. With ``RunConfig.episode_timeout_s`` (``--episode-timeout``), a worker whose episode
runs longer than that (wall clock, from hand-out) is killed and counts as a death with the cause
``timed out after T s``; when every attempt timed out, the error row says
``termination_reason="timeout"``. A timeout needs a process to kill, so with it even one worker is
a spawned process. Workers that die before they are ready, three times running, stop the run: that is
a broken set-up, not a flaky episode.

Local pool (``--workers N``, ``backend="local"``): our own loop over ``N`` spawned processes, each fed
one EpisodeKey at a time through a pipe; the parent waits on the pipes and on the process sentinels
together, so a dead worker is noticed at once (``multiprocessing.Pool`` hangs when a worker dies
mid-task; ``ProcessPoolExecutor`` breaks as a whole and cannot say which episode killed it). Workers
write their rows themselves, atomically, as they finish; they exit when the parent dies.

Ray (``backend="ray"``): one actor per worker (``num_cpus=1`` unless ``ray_actor_options`` say
otherwise, ``max_restarts=0``: the backend replaces dead actors itself, so a dead actor never keeps
receiving work, cf. ray-project/ray#50313). ``ray.init(address=ray_address)`` joins an existing
cluster; without an address (and without ``$RAY_ADDRESS``) a local Ray is started for the run and
shut down after it; an already initialised Ray (``ray.init`` called by the caller) is used as is.
Actors return the row (and the video bytes) to the driver, which writes them, so the workers need
no shared filesystem with the results directory. Per-suite ``runtime_env``: a suite may declare a
``runtime_env`` attribute on its SuiteSpec (e.g. ``{"py_executable": "/opt/libero/bin/python"}``,
``{"conda": "libero"}``, ``{"pip": [...]}``, ``{"env_vars": {...}}``); ``RunConfig.ray_runtime_env``
(``--ray-runtime-env``) is merged over it key by key. The environment must have memarena (and any
``--plugin`` module) importable, since the actor imports :mod:`memarena.backends`.
"""

from __future__ import annotations

import collections
import json
import os
import signal
import tempfile
import threading
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import results
from .episode import EpisodeKey
from .errors import MemarenaError

STARTUP_DEATHS_LIMIT = 3
RAY_START_TIMEOUT_S = 600.0  # no actor ready by then: the cluster cannot place one (resources, runtime_env)


@dataclass
class Event:
    """``kind="row"``: a row was written (status, success). ``kind="died"``: a worker died running
    ``key_id``; ``retrying`` says whether the episode runs again."""

    kind: str
    key_id: str = ""
    status: str = ""
    success: bool = False
    reason: str = ""
    retrying: bool = False


class WorkerFailed(MemarenaError):
    """Workers could not start (their constructor raised, or they died during start-up)."""


def execute(prepared: Any) -> Iterator[Event]:
    """Runs ``prepared.todo`` on the backend its config names."""
    cfg = prepared.config
    if not prepared.todo:
        return
    if cfg.backend == "ray":
        yield from run_ray(prepared)
    elif cfg.workers == 1 and cfg.episode_timeout_s is None:
        yield from run_in_process(prepared)
    else:
        yield from run_local_pool(prepared)


def _write_row(prepared: Any, row: results.EpisodeRow) -> None:
    from .runner import ResultsWriteError

    try:
        results.write_row(prepared.run_dir, row)
    except OSError as exc:
        raise ResultsWriteError(prepared.run_dir, exc) from exc


# ---- in this process -------------------------------------------------------------------------


def run_in_process(prepared: Any) -> Iterator[Event]:
    from .registry import load_plugins
    from .runner import EpisodeWorker

    load_plugins(list(prepared.config.plugins))
    worker = EpisodeWorker(prepared)
    try:
        for key in prepared.todo:
            row = worker.run(key)
            _write_row(prepared, row)
            yield Event("row", key.id, row.status, bool(row.success))
    finally:
        worker.close()


# ---- retry book-keeping shared by the pool and Ray ------------------------------------------


TIMED_OUT = "timed out after"


def _timeout_cause(limit_s: float) -> str:
    return f"{TIMED_OUT} {limit_s:g} s, killed"


def _exit_cause(exitcode: int | None) -> str:
    if exitcode is None:
        return "lost"
    if exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit code {exitcode}"


class _Retries:
    """Counts worker deaths per episode; decides retry or error row."""

    def __init__(self, prepared: Any):
        self.prepared = prepared
        self.limit = int(prepared.config.retries)
        self.causes: dict[str, list[str]] = collections.defaultdict(list)
        self.checkpoint_sha256 = ""

    def died(self, key: EpisodeKey, cause: str) -> tuple[bool, Event, results.EpisodeRow | None]:
        """Returns (retry?, the died event, the error row to write when not retrying)."""
        causes = self.causes[key.id]
        causes.append(cause)
        attempts = len(causes)
        if attempts <= self.limit:
            reason = f"worker died ({cause}) running {key.id}; retry {attempts} of {self.limit}"
            return True, Event("died", key.id, reason=reason, retrying=True), None
        return False, Event("died", key.id, reason=f"worker died ({cause}) running {key.id}; no retry left"), \
            self.error_row(key)

    def error_row(self, key: EpisodeKey) -> results.EpisodeRow:
        from .runner import _now, make_base_row

        causes = self.causes[key.id]
        row = make_base_row(self.prepared, key, self.checkpoint_sha256)
        hung = all(c.startswith(TIMED_OUT) for c in causes)
        row.status, row.success = results.STATUS_ERROR, False
        row.termination_reason = "timeout" if hung else "worker_died"
        row.failure_reason = (f"worker process died running this episode {len(causes)} time(s) "
                              f"({'; '.join(causes)}); recorded as an error after {self.limit} retr"
                              f"{'y' if self.limit == 1 else 'ies'}")
        row.info = json.dumps({"worker_deaths": causes})
        row.finished_at = _now()
        return row


def _existing_row(prepared: Any, key: EpisodeKey, written_after: float) -> Any:
    """The row a worker wrote for ``key`` before it died, if it did (then the episode is not re-run);
    a row older than the hand-out (``--retry-errors`` re-runs a key that has a row) does not count."""
    path = results.row_path(prepared.run_dir, key.id)
    try:
        if path.stat().st_mtime < written_after:
            return None
    except FileNotFoundError:
        return None
    try:
        return results.read_row_file(path).iloc[0]
    except results.CorruptResult:
        return None


# ---- local pool of spawned worker processes -------------------------------------------------


def _watch_parent(parent_pid: int) -> None:
    """A worker whose run died (SIGKILL of the parent) must not go on running episodes."""
    while True:
        time.sleep(0.5)
        if os.getppid() != parent_pid:
            os._exit(3)


def _pool_worker_main(conn: Any, prepared: Any, parent_pid: int) -> None:
    """Entry point of a spawned worker: build one EpisodeWorker, run the keys sent, write rows."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops us
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()
    from .registry import load_plugins
    from .runner import EpisodeWorker

    try:
        load_plugins(list(prepared.config.plugins))
        worker = EpisodeWorker(prepared)
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which stops the run
        conn.send(("fatal", "start", f"{type(exc).__name__}: {exc}", _picklable(exc), traceback.format_exc(limit=8)))
        return
    conn.send(("ready", os.getpid(), worker.checkpoint_sha256))
    try:
        while True:
            try:
                key = conn.recv()
            except (EOFError, OSError):
                break
            if key is None:
                break
            row = worker.run(key)
            try:
                results.write_row(prepared.run_dir, row)
            except OSError as exc:
                conn.send(("fatal", "write", f"{type(exc).__name__}: {exc}", None, ""))
                break
            conn.send(("row", key.id, row.status, bool(row.success)))
    finally:
        worker.close()


def _picklable(exc: BaseException) -> BaseException | None:
    import pickle

    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001
        return None


@dataclass
class _Slot:
    proc: Any
    conn: Any
    key: EpisodeKey | None = None
    ready: bool = False
    dead: bool = False
    sent_at: float = 0.0  # wall-clock time the current key was handed out
    timed_out: bool = False  # killed for running past the episode timeout


def run_local_pool(prepared: Any) -> Iterator[Event]:
    import multiprocessing as mp
    from multiprocessing.connection import wait

    from .runner import ResultsWriteError

    ctx = mp.get_context("spawn")  # GL/Vulkan contexts never cross a fork
    n = min(prepared.config.workers, len(prepared.todo))
    pending: collections.deque[EpisodeKey] = collections.deque(prepared.todo)
    book = _Retries(prepared)
    startup_deaths = 0
    slots: list[_Slot] = []

    def spawn() -> _Slot:
        parent_end, child_end = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_pool_worker_main, args=(child_end, prepared, os.getpid()), daemon=False,
                           name="memarena-worker")
        proc.start()
        child_end.close()
        return _Slot(proc, parent_end)

    def busy() -> bool:
        return any(s.key is not None for s in slots)

    clean = False
    try:
        slots = [spawn() for _ in range(n)]
        while pending or busy():
            for slot in slots:  # hand out work
                if slot.ready and not slot.dead and slot.key is None and pending:
                    key = pending.popleft()
                    try:
                        slot.sent_at = time.time()
                        slot.conn.send(key)
                        slot.key = key
                    except (BrokenPipeError, OSError):
                        pending.appendleft(key)  # never started: not an attempt
            waitables = {}
            for slot in slots:
                waitables[slot.conn] = slot
                waitables[slot.proc.sentinel] = slot
            limit = prepared.config.episode_timeout_s
            if limit is not None:  # a hung episode: kill its worker; its sentinel brings it to the death path
                now = time.time()
                for slot in slots:
                    if slot.key is not None and not slot.dead and not slot.timed_out and now - slot.sent_at > limit:
                        slot.timed_out = True
                        slot.proc.kill()
            for obj in wait(list(waitables), timeout=1.0):
                slot = waitables[obj]
                if slot.dead:
                    continue
                alive = slot.proc.is_alive() if obj is slot.proc.sentinel else True
                # messages first: a worker may have reported its row just before it died
                while not slot.dead:
                    try:
                        if not slot.conn.poll():
                            break
                        msg = slot.conn.recv()
                    except (EOFError, OSError):
                        alive = False
                        break
                    if msg[0] == "ready":
                        slot.ready, startup_deaths = True, 0
                        book.checkpoint_sha256 = book.checkpoint_sha256 or msg[2]
                    elif msg[0] == "row":
                        slot.key = None
                        yield Event("row", msg[1], msg[2], msg[3])
                    elif msg[0] == "fatal":
                        _, kind, text, exc, tb = msg
                        if kind == "write":
                            raise ResultsWriteError(prepared.run_dir, text)
                        if isinstance(exc, MemarenaError):
                            raise exc
                        raise WorkerFailed(f"a worker could not start: {text}\n{tb}")
                if alive and slot.proc.is_alive():
                    continue
                # the worker is gone
                slot.dead = True
                slot.proc.join(timeout=5)
                cause = _timeout_cause(limit) if slot.timed_out and limit is not None else _exit_cause(slot.proc.exitcode)
                slot.conn.close()
                if not slot.ready:
                    startup_deaths += 1
                    if startup_deaths >= STARTUP_DEATHS_LIMIT:
                        raise WorkerFailed(f"worker processes die while starting ({cause}, {startup_deaths} times running); "
                                           "run with --workers 1 to see the error in this process")
                key, slot.key = slot.key, None
                if key is not None:
                    row = _existing_row(prepared, key, written_after=slot.sent_at)
                    if row is not None:
                        yield Event("row", key.id, str(row["status"]), bool(row["success"]))
                    else:
                        retry, event, error_row = book.died(key, cause)
                        yield event
                        if retry:
                            pending.appendleft(key)
                        else:
                            _write_row(prepared, error_row)
                            yield Event("row", key.id, error_row.status, False)
            live = [s for s in slots if not s.dead]
            want = min(n, len(pending) + sum(s.key is not None for s in live))
            slots = live + [spawn() for _ in range(max(0, want - len(live)))]
        clean = True
    finally:
        _stop_slots(slots, graceful=clean)


def _stop_slots(slots: list[_Slot], graceful: bool) -> None:
    for slot in slots:
        if slot.dead:
            continue
        if graceful:
            try:
                slot.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        else:
            slot.proc.terminate()
    deadline = time.monotonic() + (30 if graceful else 5)
    for slot in slots:
        if slot.dead:
            continue
        slot.proc.join(timeout=max(0.1, deadline - time.monotonic()))
        if slot.proc.is_alive():
            slot.proc.kill()
            slot.proc.join(timeout=5)
        try:
            slot.conn.close()
        except OSError:
            pass


# ---- Ray actors ------------------------------------------------------------------------------


class RayEpisodeActor:
    """Body of a Ray actor: one EpisodeWorker (so one simulator) for the actor's lifetime."""

    def __init__(self, prepared: Any):
        from .registry import load_plugins
        from .runner import EpisodeWorker

        load_plugins(list(prepared.config.plugins))
        self.staging = Path(tempfile.mkdtemp(prefix="memarena-video-"))
        self.worker = EpisodeWorker(prepared, video_dir=self.staging)

    def ready(self) -> tuple[int, str]:
        return os.getpid(), self.worker.checkpoint_sha256

    def run(self, key: EpisodeKey) -> tuple[results.EpisodeRow, bytes | None]:
        row = self.worker.run(key)
        data = None
        if row.video_path:
            staged = self.staging / Path(row.video_path).name
            data = staged.read_bytes()
            staged.unlink(missing_ok=True)
        return row, data

    def close(self) -> None:
        import shutil

        self.worker.close()
        shutil.rmtree(self.staging, ignore_errors=True)


def runtime_env_for(prepared: Any) -> dict[str, Any]:
    """The suite's ``runtime_env`` (a SuiteSpec attribute, when the suite declares one) with the
    run's ``ray_runtime_env`` merged over it; ``env_vars`` are merged key by key."""
    suite_env = dict(getattr(prepared.spec, "runtime_env", None) or {})
    run_env = dict(prepared.config.ray_runtime_env or {})
    merged = suite_env | run_env
    if "env_vars" in suite_env and "env_vars" in run_env:
        merged["env_vars"] = dict(suite_env["env_vars"]) | dict(run_env["env_vars"])
    return merged


def ray_actor_options(prepared: Any) -> dict[str, Any]:
    options: dict[str, Any] = {"num_cpus": 1} | dict(prepared.config.ray_actor_options or {})
    options |= {"max_restarts": 0, "max_task_retries": 0}
    env = runtime_env_for(prepared)
    if env:
        options["runtime_env"] = env
    return options


def _ray_init(address: str | None) -> bool:
    """Connects to (or starts) Ray; returns whether this call started it (then we shut it down)."""
    import ray

    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(include_dashboard=False, log_to_driver=False)
    return True


def _write_video(prepared: Any, row: results.EpisodeRow, data: bytes | None) -> None:
    from . import video
    from .runner import ResultsWriteError

    if not row.video_path or data is None:
        return
    path = Path(prepared.run_dir) / row.video_path
    try:
        results.atomic_write_bytes(path, data)
    except OSError as exc:
        raise ResultsWriteError(prepared.run_dir, exc) from exc
    if video.sha256_file(path) != row.video_sha256:
        raise ResultsWriteError(prepared.run_dir, f"{path} does not match the sha256 the actor reported")


def _ray_cause(exc: BaseException) -> str:
    """One line saying why an actor died, from Ray's multi-line message."""
    import re

    text = str(exc)
    exit_type = re.search(r"Worker exit type: (\w+)", text)
    pid = re.search(r"(?:pid|PID):? (\d+)", text)
    parts = [f"pid {pid.group(1)}"] if pid else []
    parts += [f"exit type {exit_type.group(1)}"] if exit_type else []
    if not parts:
        first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
        parts = [first[:160]]
    return f"Ray actor died: {type(exc).__name__}, {', '.join(parts)}"


def run_ray(prepared: Any) -> Iterator[Event]:
    import ray
    from ray.exceptions import GetTimeoutError, RayActorError, RayTaskError

    try:
        from ray.exceptions import WorkerCrashedError
    except ImportError:  # pragma: no cover
        WorkerCrashedError = RayActorError  # noqa: N806

    started_here = _ray_init(prepared.config.ray_address)
    actor_cls = ray.remote(RayEpisodeActor).options(**ray_actor_options(prepared))
    n = min(prepared.config.workers, len(prepared.todo))
    pending: collections.deque[EpisodeKey] = collections.deque(prepared.todo)
    book = _Retries(prepared)
    startup_deaths = 0

    @dataclass
    class Actor:
        handle: Any
        ready_ref: Any
        ready: bool = False
        key: EpisodeKey | None = None
        ref: Any = None
        sent_at: float = 0.0  # monotonic time the current key was handed out

    def spawn() -> Actor:
        handle = actor_cls.remote(prepared)
        return Actor(handle, handle.ready.remote())

    actors = [spawn() for _ in range(n)]
    waiting_since: float | None = time.monotonic()
    clean = False
    try:
        while pending or any(a.key is not None for a in actors):
            if any(a.ready for a in actors):
                waiting_since = None
            elif waiting_since is None:
                waiting_since = time.monotonic()
            elif time.monotonic() - waiting_since > RAY_START_TIMEOUT_S:
                raise WorkerFailed(
                    f"no Ray actor started within {RAY_START_TIMEOUT_S:.0f}s; the cluster may lack the resources "
                    f"{ray_actor_options(prepared)} asks for (available: {ray.available_resources()}) or the "
                    "runtime_env may fail to build (see the Ray logs)")
            for a in actors:
                if a.ready and a.key is None and pending:
                    a.key = pending.popleft()
                    a.ref = a.handle.run.remote(a.key)
                    a.sent_at = time.monotonic()
            by_ref = {}
            for a in actors:
                by_ref[a.ref if a.ready else a.ready_ref] = a
            by_ref.pop(None, None)
            done, _ = ray.wait(list(by_ref), num_returns=1, timeout=1.0)
            dead: list[tuple[Actor, str]] = []
            for ref in done:
                a = by_ref[ref]
                try:
                    value = ray.get(ref, timeout=60)
                except (RayActorError, WorkerCrashedError) as exc:
                    if getattr(exc, "actor_init_failed", False):
                        raise WorkerFailed(f"a Ray actor could not start: {exc}") from exc
                    dead.append((a, _ray_cause(exc)))
                    continue
                except GetTimeoutError:
                    continue
                except RayTaskError as exc:  # a bug outside the episode (the episode catches its own)
                    if not a.ready:
                        raise WorkerFailed(f"a Ray actor could not start: {exc}") from exc
                    raise
                if not a.ready:
                    a.ready, startup_deaths = True, 0
                    book.checkpoint_sha256 = book.checkpoint_sha256 or value[1]
                    continue
                row, data = value
                key, a.key, a.ref = a.key, None, None
                _write_video(prepared, row, data)
                _write_row(prepared, row)
                yield Event("row", key.id, row.status, bool(row.success))
            limit = prepared.config.episode_timeout_s
            if limit is not None:  # a hung episode: its actor is killed like a dead one
                now = time.monotonic()
                dead += [(a, _timeout_cause(limit)) for a in actors if a.key is not None and now - a.sent_at > limit
                         and all(a is not d for d, _ in dead)]
            for a, cause in dead:
                try:
                    ray.kill(a.handle, no_restart=True)
                except Exception:  # noqa: BLE001 - it is dead already
                    pass
                actors.remove(a)
                if not a.ready:
                    startup_deaths += 1
                    if startup_deaths >= STARTUP_DEATHS_LIMIT:
                        raise WorkerFailed(f"Ray actors die while starting ({cause}, {startup_deaths} times running); "
                                           "check the runtime_env and that memarena imports on the workers")
                key, a.key = a.key, None
                if key is not None:
                    retry, event, error_row = book.died(key, cause)
                    yield event
                    if retry:
                        pending.appendleft(key)
                    else:
                        _write_row(prepared, error_row)
                        yield Event("row", key.id, error_row.status, False)
            want = min(n, len(pending) + sum(a.key is not None for a in actors))
            actors += [spawn() for _ in range(max(0, want - len(actors)))]
        clean = True
    finally:
        for a in actors:
            try:
                if clean and a.ready:  # close simulators; after an error or Ctrl-C just kill
                    ray.get(a.handle.close.remote(), timeout=30)
            except Exception:  # noqa: BLE001 - best effort
                pass
            try:
                ray.kill(a.handle, no_restart=True)
            except Exception:  # noqa: BLE001
                pass
        if started_here:
            ray.shutdown()
