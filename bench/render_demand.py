"""Demand rendering against ``--render all`` on the same episodes, side by side in one process.

    .venv/bin/python bench/render_demand.py [--case mikasa-short mikasa-long libero] [--episodes 2] [--rounds 1]

Cases (each runs the same episode keys in both modes):

* ``mikasa-short``: RememberColor3-VLA-v0, ``--policy native`` with the default reference actor
  (its executor runs closed-loop between decisions every 8 steps; it reads no camera; native at
  ``f_v = 20`` keeps every history frame, so only the wrist camera is saved).
* ``mikasa-long``: RememberColor3-Long-VLA-v0 of ``mikasa-vla`` for its full 600 steps with the
  ``zero`` actor (reads nothing, never succeeds; decisions every 8 steps) and native memory at ``f_v = 2`` fps, ``T_w = 60`` s (K = 120, stride 10; memory options, so the
  run is off-protocol): the samples every 10 steps plus the frames of the decisions.
* ``libero``: the first LIBERO task for ``--libero-steps`` (100) steps with an actor that reads the wrist camera (and its
  memory) at decisions only and returns a chunk of H actions, as a VLA does; native at stride 10.

Each mode has its own :class:`~memarena.run.worker.EpisodeWorker` (its own simulator, built before
timing). Episodes run in ABBA order (demand, all, all, demand per round) and their wall times are
summed, so load drift biases neither side; the load average before and after is printed. Rows are
compared column by column: a ratio is only meaningful if the rows are identical. Each case runs in
its own process.

For every case the bench also prints the **render bound**: the demand run's actions and render
requests (recorded in its first pass) replayed on a bare adapter, against the same actions with
everything rendered, ABBA. No memory, actor or runner runs, so this is the most demand rendering can
give on those episodes with this renderer; the runner's ratio can approach it, not pass it.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mikasa_overhead import Trace, recording, replay  # noqa: E402

from memarena.demand import RENDER_ALL, RENDER_NONE, cameras  # noqa: E402
from memarena.registry import SUITES, load_object, register_actor, register_suite  # noqa: E402
from memarena.run.config import RunConfig  # noqa: E402
from memarena.run.prepare import prepare  # noqa: E402
from memarena.run.worker import EpisodeWorker  # noqa: E402

COMPARED = ("success", "steps", "termination_reason", "decisions", "tokens_per_decision_mean", "memory_bytes_peak")


class ChunkedWristActor:
    """Reads the wrist camera at decisions; a seeded chunk of H small actions (gripper open)."""

    name, reads_privileged, checkpoint_sha256 = "chunked-wrist", False, ""

    def __init__(self, suite, **options):
        self.suite = suite

    def render_demand(self, decision):
        return cameras("wrist") if decision else RENDER_NONE

    def reset(self, key, instruction, action_spec):
        self.rng, self.spec = key.rng("bench.chunked"), action_spec

    def act(self, context, frame):
        _ = float(frame.current_images["wrist"].mean())  # reads what it declared
        chunk = self.rng.uniform(-0.3, 0.3, (self.suite.memory.horizon, self.spec.dim)).astype(np.float32)
        chunk[:, -1] = -1.0
        return chunk

    def close(self):
        pass


def case_config(case: str, out: str, libero_steps: int = 100) -> RunConfig:
    if case == "mikasa-short":
        return RunConfig(suite="mikasa", policy="native", tasks=("RememberColor3-VLA-v0",), output=out)
    if case == "mikasa-long":
        return RunConfig(suite="mikasa-vla", policy="native", actor="zero", tasks=("RememberColor3-Long-VLA-v0",),
                         memory_options={"T_w": 60, "f_v": 2}, output=out)
    if case == "libero":
        spec = SUITES.get("libero")
        task = dataclasses.replace(spec.card.tasks[0], max_steps=libero_steps)
        register_suite("libero-bench", dataclasses.replace(spec, card=dataclasses.replace(spec.card, name="libero-bench",
                                                                                            tasks=(task,))))
        register_actor("chunked-wrist", ChunkedWristActor)
        return RunConfig(suite="libero-bench", policy="native", actor="chunked-wrist", tasks=(task.name,), output=out)
    raise SystemExit(f"unknown case {case!r}")


def render_bound(suite: str, task: str, keys: list, trace: Trace) -> tuple[float, float]:
    """Seconds of a bare adapter of ``suite`` stepping the recorded episodes ``trace`` with their
    recorded requests (``demand``) and with everything rendered (``all``), ABBA per key."""
    spec = SUITES.get(suite)
    adapter = load_object(spec.adapter)(spec, **spec.adapter_options)
    adapter.make(task)
    adapter.reset(keys[0])  # the first reset captures every camera once (the placeholders' shapes)
    seconds = {"demand": 0.0, "all": 0.0}
    try:
        for key in keys:
            first, plan = trace[key.episode_index]
            everything = [(action, RENDER_ALL) for action, _ in plan]
            for mode in ("demand", "all", "all", "demand"):
                t0 = time.perf_counter()
                replay(adapter, key, first, plan) if mode == "demand" else replay(adapter, key, RENDER_ALL, everything)
                seconds[mode] += time.perf_counter() - t0
    finally:
        adapter.close()
    return seconds["demand"], seconds["all"]


def measure(case: str, episodes: int, rounds: int, libero_steps: int = 100) -> None:
    with tempfile.TemporaryDirectory() as out:
        base = case_config(case, out, libero_steps)
        workers = {}
        for mode in ("demand", "all"):
            prepared = prepare(dataclasses.replace(base, render=mode, episodes=episodes, workers=1, run_name=mode))
            workers[mode] = EpisodeWorker(prepared)
        keys = list(workers["demand"].p.todo)
        adapter_class = load_object(workers["demand"].p.spec.adapter)
        for w in workers.values():  # build the simulators before timing
            w._adapter_for(keys[0].task)
        load0 = os.getloadavg()[0]
        seconds = {"demand": 0.0, "all": 0.0}
        steps = {"demand": 0, "all": 0}
        rows = {"demand": {}, "all": {}}
        trace: Trace = {}
        for _ in range(rounds):
            for key in keys:
                for mode in ("demand", "all", "all", "demand"):
                    record = mode == "demand" and key.episode_index not in trace
                    t0 = time.perf_counter()
                    with recording(trace, adapter_class) if record else contextlib.nullcontext():
                        row = workers[mode].run(key)
                    seconds[mode] += time.perf_counter() - t0
                    steps[mode] += row.steps
                    rows[mode][key.id] = row
        for w in workers.values():
            w.close()
    same = all(getattr(rows["demand"][k], c) == getattr(rows["all"][k], c) for k in rows["all"] for c in COMPARED)
    bad = [k for k in rows["all"] if rows["all"][k].status != "ok"]
    print(f"\n{case}: {len(keys)} episodes x {2 * rounds} per mode; load average {load0:.1f} -> "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; rows identical: {same}"
          + (f"; NOT ok: {bad}" if bad else ""))
    print(f"{'mode':<8}{'steps':>8}{'seconds':>10}{'steps/s':>10}")
    for mode in ("all", "demand"):
        print(f"{mode:<8}{steps[mode]:>8}{seconds[mode]:>10.2f}{steps[mode] / seconds[mode]:>10.2f}")
    print(f"demand / all speed-up: {seconds['all'] / seconds['demand']:.2f}x")
    if trace:
        demand_s, all_s = render_bound(base.suite, keys[0].task, keys, trace)
        print(f"render bound (the demand run's actions and requests on a bare adapter, against everything rendered): "
              f"{all_s / demand_s:.2f}x ({all_s:.2f} s / {demand_s:.2f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", nargs="+", default=["mikasa-short", "mikasa-long", "libero"],
                    choices=["mikasa-short", "mikasa-long", "libero"])
    ap.add_argument("--episodes", type=int, default=2, help="episode keys per case")
    ap.add_argument("--rounds", type=int, default=1, help="ABBA rounds (each runs every key twice per mode)")
    ap.add_argument("--libero-steps", type=int, default=100, help="step limit of the LIBERO case's episodes")
    args = ap.parse_args()
    if len(args.case) == 1:
        measure(args.case[0], args.episodes, args.rounds, args.libero_steps)
        return
    # one process per case, so no case runs beside an earlier case's simulators: all three cases in
    # one process once gave the LIBERO case 1.9x against 3.1x on its own (cause not isolated)
    for case in args.case:
        subprocess.run([sys.executable, __file__, "--case", case, "--episodes", str(args.episodes), "--rounds",
                        str(args.rounds), "--libero-steps", str(args.libero_steps)], check=True)


if __name__ == "__main__":
    main()
