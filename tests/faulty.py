"""A test-only suite that fails on purpose, for the fault-injection and scale tests.

It reuses the toy suite's frames, memory and actors; each task injects one deterministic fault:

- ``flaky``: the simulator raises in its first step on 10% of episodes (``episode_index % 10 == 3``).
- ``selfkill``: odd episodes SIGKILL their own worker process in their first step, once per
  episode (a marker file under ``$FAULTY_MARKERS`` remembers the attempt), then run normally.
- ``alwayskill``: SIGKILLs its worker on every attempt.
- ``probe``: reports ``$FAULTY_PROBE``, the worker's pid and its Python in the row's ``info``.
- ``slow``: sleeps ``$FAULTY_SLEEP`` seconds (default 0.05) per step.
- ``noassets``: AssetsMissing at ``make`` (an infrastructure error).
- ``hang``: hangs in its first step: episode 0 on every attempt, episode 1 on its first attempt only
  (a marker file under ``$FAULTY_MARKERS``).
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import signal
import sys
import time
from pathlib import Path

import toy  # noqa: F401 - registers toy-last, toy-oracle

from memarena.actor import ActorBase
from memarena.errors import AssetsMissing
from memarena.registry import ACTORS, SUITES
from memarena.suites import ProtocolCard, SuiteSpec, TaskSpec

CARD = ProtocolCard(
    name="faulty", title="Faulty (test only)", version="1", seed_base=7000, control_hz=10.0,
    tasks=(TaskSpec("flaky", "faults", max_steps=4, episodes=20), TaskSpec("selfkill", "faults", max_steps=4, episodes=4),
           TaskSpec("alwayskill", "faults", max_steps=4, episodes=1), TaskSpec("probe", "faults", max_steps=2, episodes=2),
           TaskSpec("slow", "faults", max_steps=4, episodes=40), TaskSpec("noassets", "faults", max_steps=4, episodes=2),
           TaskSpec("hang", "faults", max_steps=4, episodes=2)),
)


class FaultyAdapter(toy.ToyAdapter):
    def make(self, task: str) -> None:
        if task == "noassets":
            raise AssetsMissing("faulty asset pack", "set FAULTY_ASSETS")
        self.task, self.makes = task, self.makes + 1

    def reset(self, key):
        self.key = key
        return super().reset(key)

    def _kill_self(self) -> None:
        time.sleep(0.05)  # mid-episode: reset done, the first action on its way
        os.kill(os.getpid(), signal.SIGKILL)

    def step(self, action):
        key, first = self.key, self.step_i == 0
        if self.task == "flaky" and first and key.episode_index % 10 == 3:
            raise RuntimeError("injected simulator fault")
        if self.task == "alwayskill" and first:
            self._kill_self()
        if self.task == "selfkill" and first and key.episode_index % 2 == 1:
            marker = Path(os.environ["FAULTY_MARKERS"]) / key.id
            if not marker.exists():
                marker.touch()
                self._kill_self()
        if self.task == "hang" and first:
            marker = Path(os.environ["FAULTY_MARKERS"]) / key.id
            if key.episode_index == 0 or not marker.exists():
                marker.touch()
                time.sleep(3600)
        if self.task == "slow":
            time.sleep(float(os.environ.get("FAULTY_SLEEP", "0.05")))
        result = super().step(action)
        if self.task == "probe":
            result = dataclasses.replace(result, info={"probe": os.environ.get("FAULTY_PROBE", ""), "pid": os.getpid(),
                                                         "python": sys.executable})
        return result


class UnbuildableActor(ActorBase):
    """Builds in the planning process, fails in every worker: a broken worker environment."""

    name = "unbuildable"

    def __init__(self, suite, **options):
        if multiprocessing.parent_process() is not None:
            raise RuntimeError("this worker's environment is broken")
        super().__init__(suite, **options)


SUITE = SuiteSpec(card=CARD, memory=toy.TOY_MEMORY, adapter="faulty:FaultyAdapter")

if "faulty" not in SUITES:
    SUITES.register("faulty", SUITE, origin="tests")
    ACTORS.register("unbuildable", UnbuildableActor, origin="tests")
