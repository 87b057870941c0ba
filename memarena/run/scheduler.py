"""One scheduler for every multi-worker backend: hand out keys, notice deaths, retry, respawn.

A :class:`Transport` reaches the workers (spawned processes for the local pool, Ray actors for
``--backend ray``); the scheduler does the rest the same way for both:

* every worker owns one simulator and runs one key at a time; a ready worker gets the next key of
  the task its simulator holds, so each worker builds few simulators (:func:`next_key`);
* a worker that dies mid-episode (SIGKILL, the OOM killer, a segfaulting simulator, a lost node) is
  replaced and its episode runs again, up to ``RunConfig.retries`` times; after that the episode is
  written as an ``error`` row (``termination_reason="worker_died"``, or ``"timeout"`` when every
  attempt timed out) whose ``failure_reason`` lists every attempt's cause. If the dead worker had
  already written the episode's row, the row stands and nothing re-runs;
* with ``RunConfig.episode_timeout_s`` a worker whose episode runs longer than that (wall clock, from
  hand-out) is killed and counts as a death with the cause ``timed out after T s``;
* workers that die before they are ready, :data:`STARTUP_DEATHS_LIMIT` times running, stop the run:
  that is a broken set-up, not a flaky episode.
"""

from __future__ import annotations

import collections
import json
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Protocol

from memarena import provenance
from memarena.episode import EpisodeKey
from memarena.errors import MemarenaError
from memarena.run import results
from memarena.run.prepare import Prepared
from memarena.run.results import ResultsWriteError
from memarena.run.worker import make_base_row

STARTUP_DEATHS_LIMIT = 3
TIMED_OUT = "timed out after"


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


@dataclass
class Slot:
    """One worker as the scheduler sees it; ``handle`` is the transport's own."""

    handle: Any
    key: EpisodeKey | None = None
    ready: bool = False
    dead: bool = False
    sent_at: float = 0.0  # monotonic time the current key was handed out (for the episode timeout)
    sent_wall: float = 0.0  # wall-clock time of the hand-out (compared with a row file's mtime)
    task: str | None = None  # the task of the last key handed out: the one its simulator holds


class Transport(Protocol):
    """How the scheduler reaches its workers.

    ``poll`` waits up to ``timeout_s`` and returns what happened, per slot: ``("ready", checkpoint_sha256)``,
    ``("row", status, success)`` once the episode's row is written (by the worker or by the transport),
    or ``("dead", cause)``. A worker that reports a fatal error makes ``poll`` raise.
    """

    start_timeout_s: float | None

    def spawn(self) -> Slot: ...
    def send(self, slot: Slot, key: EpisodeKey) -> bool: ...
    def poll(self, slots: list[Slot], timeout_s: float) -> list[tuple[Slot, tuple]]: ...
    def kill(self, slot: Slot) -> None: ...
    def close(self, slots: list[Slot], graceful: bool) -> None: ...
    def startup_failure(self, cause: str, times: int) -> str: ...
    def start_timeout_message(self) -> str: ...


def timeout_cause(limit_s: float) -> str:
    return f"{TIMED_OUT} {limit_s:g} s, killed"


def exit_cause(exitcode: int | None) -> str:
    """A process's exit, in words."""
    if exitcode is None:
        return "lost"
    if exitcode < 0:
        try:
            return f"killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"killed by signal {-exitcode}"
    return f"exit code {exitcode}"


def write_row(prepared: Prepared, row: results.EpisodeRow) -> None:
    try:
        results.write_row(prepared.run_dir, row)
    except OSError as exc:
        raise ResultsWriteError(prepared.run_dir, exc) from exc


class _Retries:
    """Counts worker deaths per episode; decides retry or error row."""

    def __init__(self, prepared: Prepared):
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
        causes = self.causes[key.id]
        row = make_base_row(self.prepared, key, self.checkpoint_sha256)
        hung = all(c.startswith(TIMED_OUT) for c in causes)
        row.status, row.success = results.STATUS_ERROR, False
        row.termination_reason = "timeout" if hung else "worker_died"
        row.failure_reason = (f"worker process died running this episode {len(causes)} time(s) "
                              f"({'; '.join(causes)}); recorded as an error after {self.limit} retr"
                              f"{'y' if self.limit == 1 else 'ies'}")
        row.info = json.dumps({"worker_deaths": causes})
        row.finished_at = provenance.now()
        return row


def _existing_row(prepared: Prepared, key: EpisodeKey, written_after: float) -> Any:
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


def next_key(pending: collections.deque[EpisodeKey], task: str | None, claimed: set[str]) -> EpisodeKey:
    """Takes from ``pending`` the next key for a worker whose simulator holds ``task``: that task's
    next key; else the first key of a task no other worker holds (``claimed``); else the first key
    of the task with the most keys left. A worker changes task only when it must, since each change
    builds a simulator (5-10 s for MIKASA, more for LIBERO); keys of one task keep their order. Rows
    do not depend on which worker runs a key."""
    left = collections.Counter(k.task for k in pending)
    if task not in left:
        free = next((k.task for k in pending if k.task not in claimed), None)
        task = free if free is not None else max(left, key=left.__getitem__)  # ties: the first in plan order
    key = next(k for k in pending if k.task == task)
    pending.remove(key)
    return key


def schedule(prepared: Prepared, transport: Transport) -> Iterator[Event]:
    """Runs ``prepared.todo`` on ``min(workers, len(todo))`` workers of ``transport``."""
    n = min(prepared.config.workers, len(prepared.todo))
    limit = prepared.config.episode_timeout_s
    pending: collections.deque[EpisodeKey] = collections.deque(prepared.todo)
    book = _Retries(prepared)
    startup_deaths = 0
    slots: list[Slot] = []
    waiting_since = time.monotonic()

    def died(slot: Slot, cause: str) -> Iterator[Event]:
        nonlocal startup_deaths
        slot.dead = True
        transport.kill(slot)
        if not slot.ready:
            startup_deaths += 1
            if startup_deaths >= STARTUP_DEATHS_LIMIT:
                raise WorkerFailed(transport.startup_failure(cause, startup_deaths))
        key, slot.key = slot.key, None
        if key is None:
            return
        row = _existing_row(prepared, key, written_after=slot.sent_wall)
        if row is not None:
            yield Event("row", key.id, str(row["status"]), bool(row["success"]))
            return
        retry, event, error_row = book.died(key, cause)
        yield event
        if retry:
            pending.appendleft(key)
        else:
            write_row(prepared, error_row)
            yield Event("row", key.id, error_row.status, False)

    clean = False
    try:
        slots = [transport.spawn() for _ in range(n)]
        while pending or any(s.key is not None for s in slots):
            if any(s.ready for s in slots) or transport.start_timeout_s is None:
                waiting_since = time.monotonic()
            elif time.monotonic() - waiting_since > transport.start_timeout_s:
                raise WorkerFailed(transport.start_timeout_message())
            for slot in slots:  # hand out work
                if slot.ready and not slot.dead and slot.key is None and pending:
                    claimed = {s.task for s in slots if s is not slot and not s.dead and s.task is not None}
                    key = next_key(pending, slot.task, claimed)
                    slot.sent_at, slot.sent_wall = time.monotonic(), time.time()
                    if transport.send(slot, key):
                        slot.key, slot.task = key, key.task
                    else:
                        pending.appendleft(key)  # never started: not an attempt
            for slot, msg in transport.poll([s for s in slots if not s.dead], timeout_s=1.0):
                if slot.dead:
                    continue
                if msg[0] == "ready":
                    slot.ready, startup_deaths = True, 0
                    book.checkpoint_sha256 = book.checkpoint_sha256 or msg[1]
                elif msg[0] == "row":
                    key, slot.key = slot.key, None
                    yield Event("row", key.id if key else "", msg[1], bool(msg[2]))
                elif msg[0] == "dead":
                    yield from died(slot, msg[1])
            if limit is not None:  # a hung episode: kill its worker, which counts as a death
                now = time.monotonic()
                for slot in slots:
                    if slot.key is not None and not slot.dead and now - slot.sent_at > limit:
                        yield from died(slot, timeout_cause(limit))
            live = [s for s in slots if not s.dead]
            want = min(n, len(pending) + sum(s.key is not None for s in live))
            slots = live + [transport.spawn() for _ in range(max(0, want - len(live)))]
        clean = True
    finally:
        transport.close([s for s in slots if not s.dead], graceful=clean)
