"""Env steps/s of MIKASA-Robo through the memarena runner against a bare loop over the same adapter,
same episode keys, side by side in one process.

    .venv/bin/python bench/mikasa_overhead.py [--task RememberColor3-VLA-v0] [--episodes 3]
                                              [--actor reference] [--policy native] [--bare replay]

Both loops build the env once and run ``episodes + 1`` episodes; the first (which includes building
the env, 5-9 s) is dropped from both, so the numbers are steady-state steps per second. The loops run
``--rounds`` times in BAAB order (runner, bare, bare, runner, ...) and their steps and seconds are
summed, so a machine whose load drifts during the run biases neither side; the load average is printed
since other processes on a small machine move both figures.

The bare loop is ``adapter.reset(key)`` then ``adapter.step(action)`` until success or the step
limit, timed around the loop. With ``--bare replay`` (default) it steps exactly the actions the
runner's first pass stepped, with the render request the runner made at each step, so both loops do
the same simulator and renderer work and the ratio is the harness's own cost: memory writes and
reads, the actor, action validation, the demand schedule and row bookkeeping. ``--bare zeros``
steps zero actions and renders the history camera at every step; ``--bare zeros-all`` both cameras
(the adapter without a request). Those compare unlike work for an actor that moves the arm or ends
episodes early. The runner's figure is steps / ``wall_time_s`` of its rows; the replay's recording
(one array copy per step) is inside it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
import time

import numpy as np
from memarena.adapters.mikasa import MikasaAdapter

from memarena.demand import RENDER_ALL, RenderRequest
from memarena.registry import SUITES
from memarena.run import results
from memarena.run.runner import RunConfig, run

BARE = ("replay", "zeros", "zeros-all")
ZERO_RENDER = {"zeros": RenderRequest(history=True, cameras=frozenset()), "zeros-all": RENDER_ALL}
Trace = dict[int, tuple[RenderRequest, list[tuple[np.ndarray, RenderRequest]]]]  # episode index -> reset, steps


@contextlib.contextmanager
def recording(trace: Trace, adapter_class: type = MikasaAdapter):
    """Records every reset's request and every step's (action, request) of ``adapter_class``, by episode."""
    reset, step = adapter_class.reset, adapter_class.step
    current: list = []

    def rec_reset(self, key, render=RENDER_ALL):
        current[:] = [[]]
        trace[key.episode_index] = (render, current[0])
        return reset(self, key, render)

    def rec_step(self, action, render=RENDER_ALL):
        current[0].append((np.array(action, copy=True), render))
        return step(self, action, render)

    adapter_class.reset, adapter_class.step = rec_reset, rec_step
    try:
        yield trace
    finally:
        adapter_class.reset, adapter_class.step = reset, step


def replay(adapter, key, first: RenderRequest, plan: list[tuple[np.ndarray, RenderRequest]]) -> int:
    """Resets ``adapter`` to ``key`` with request ``first``, steps ``plan``'s (action, request) pairs
    until the episode ends; returns the steps taken."""
    adapter.reset(key, render=first)
    n = 0
    for action, request in plan:
        result = adapter.step(adapter.action_spec.validate(action), render=request)
        n += 1
        if result.success or result.terminated or result.truncated:
            break
    return n


def bare_loop(suite: str, task: str, episodes: int, bare: str = "replay", trace: Trace | None = None) -> tuple[int, float]:
    """(steps, seconds) over episodes 1..episodes (episode 0 warms up): the runner's ``trace`` replayed,
    or zero actions."""
    spec = SUITES.get(suite)
    card = spec.card
    adapter = MikasaAdapter(spec)
    adapter.make(task)
    limit = card.task(task).max_steps
    zero = np.zeros(adapter.action_spec.dim, np.float32)
    steps, seconds = 0, 0.0
    try:
        for i in range(episodes + 1):
            if bare == "replay":
                first, plan = trace[i]
            else:
                first, plan = ZERO_RENDER[bare], [(zero, ZERO_RENDER[bare])] * limit
            t0 = time.perf_counter()
            n = replay(adapter, card.key(task, i), first, plan)
            if i > 0:
                steps, seconds = steps + n, seconds + time.perf_counter() - t0
    finally:
        adapter.close()
    return steps, seconds


def runner_loop(suite: str, task: str, episodes: int, actor: str, policy: str, trace: Trace | None = None) -> tuple[int, float]:
    with tempfile.TemporaryDirectory() as out, (recording(trace) if trace is not None else contextlib.nullcontext()):
        # one worker runs in this process, so the recording sees the runner's adapter
        summary = run(RunConfig(suite=suite, policy=policy, actor=actor, tasks=(task,), episodes=episodes + 1,
                                output=out, workers=1))
        rows = results.read_run(summary.run_dir)[0].sort_values("episode_index")
        rows = rows[rows["episode_index"] > 0]
        return int(rows["steps"].sum()), float(rows["wall_time_s"].sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", default="mikasa")
    ap.add_argument("--task", default="RememberColor3-VLA-v0")
    ap.add_argument("--episodes", type=int, default=3, help="timed episodes per loop (one more warms up)")
    ap.add_argument("--actor", default="reference", help="the runner's actor (memarena run's default: reference)")
    ap.add_argument("--policy", default="native")
    ap.add_argument("--rounds", type=int, default=1, help="BAAB rounds (each runs both loops twice)")
    ap.add_argument("--bare", choices=BARE, default="replay", help="what the bare loop steps (see the module docstring)")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    totals = {"bare": [0, 0.0], "runner": [0, 0.0]}
    trace: Trace | None = None
    for _ in range(args.rounds):
        for which in ("runner", "bare", "bare", "runner"):
            if which == "bare":
                steps, seconds = bare_loop(args.suite, args.task, args.episodes, args.bare, trace)
            else:
                record = {} if args.bare == "replay" and trace is None else None
                steps, seconds = runner_loop(args.suite, args.task, args.episodes, args.actor, args.policy, record)
                trace = record if record is not None else trace
            totals[which][0] += steps
            totals[which][1] += seconds
    (bare_steps, bare_s), (run_steps, run_s) = totals["bare"], totals["runner"]
    bare_rate, run_rate = bare_steps / bare_s, run_steps / run_s
    print(f"{args.task}, {args.episodes} timed episodes x {2 * args.rounds} per loop, actor {args.actor}, "
          f"memory {args.policy}, bare loop {args.bare}; load average {load0:.1f} -> {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"{'loop':<10}{'steps':>8}{'seconds':>10}{'steps/s':>10}")
    print(f"{'bare':<10}{bare_steps:>8}{bare_s:>10.2f}{bare_rate:>10.2f}")
    print(f"{'runner':<10}{run_steps:>8}{run_s:>10.2f}{run_rate:>10.2f}")
    if args.bare == "replay" and bare_steps != run_steps:
        print(f"note: the replay stepped {bare_steps} steps against the runner's {run_steps}: the simulator did not "
              "follow the same path")
    print(f"runner / bare steps/s: {run_rate / bare_rate:.3f}  (overhead {100 * (1 - run_rate / bare_rate):.1f}%)")


if __name__ == "__main__":
    main()
