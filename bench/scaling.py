"""Episodes per second with 1 worker, N worker processes and N Ray actors on this machine, side by side.

    python bench/scaling.py                      # MIKASA RememberColor3-VLA-v0 if it imports, else the toy suite
    python bench/scaling.py --plan toy --episodes 40 --sleep 0.2
    python bench/scaling.py --plan mikasa --episodes 4 --workers 2 --actor random

Each configuration runs the same plan into a fresh directory; the time is the wall clock of
``memarena.run.runner.run`` (worker start-up and simulator construction included: that is what a user
waits for); "steady ep/s" counts rows per second between the first and the last row written, so
it leaves start-up out. Ray is started before the clock for its row (joining an existing cluster is the use
case), its actors start inside it. The last column says whether every EpisodeKey got the same
success and step count as with 1 worker (it must). The toy plan sleeps instead of simulating, so
it shows the harness's overhead and an upper bound on scaling, not a simulator's.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _mikasa_problem() -> str | None:
    for module in ("mani_skill", "memarena.adapters.mikasa"):
        try:
            importlib.import_module(module)
        except Exception as exc:  # noqa: BLE001
            return f"{module}: {type(exc).__name__}: {exc}"
    return None


def _use_toy(sleep: float) -> None:
    tests = str(ROOT / "tests")
    sys.path.insert(0, tests)
    os.environ["PYTHONPATH"] = os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    os.environ["TOY_SLEEP"] = str(sleep)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plan", choices=("auto", "mikasa", "toy"), default="auto")
    ap.add_argument("--episodes", type=int, default=None, help="episodes (default: mikasa 4, toy 40)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--actor", default=None, help="default: mikasa random, toy random")
    ap.add_argument("--sleep", type=float, default=0.2, help="toy: seconds per simulated step")
    ap.add_argument("--no-ray", action="store_true")
    args = ap.parse_args()

    from memarena.run import results
    from memarena.run.runner import RunConfig, run

    problem = _mikasa_problem() if args.plan in ("auto", "mikasa") else "not asked for"
    if args.plan == "mikasa" and problem:
        sys.exit(f"MIKASA plan unavailable: {problem}")
    if problem is None:
        plan = "MIKASA RememberColor3-VLA-v0 (real simulator: ManiSkill3, CPU rendering)"
        base = dict(suite="mikasa", policy="native", actor=args.actor or "random", tasks=("RememberColor3-VLA-v0",),
                    episodes=args.episodes or 4)
    else:
        _use_toy(args.sleep)
        plan = f"toy suite, task sleepy, {args.sleep}s sleep per step (no simulator; MIKASA: {problem})"
        base = dict(suite="toy", policy="toy-last", actor=args.actor or "random", tasks=("sleepy",),
                    episodes=args.episodes or 40, plugins=("toy",))
    n = args.workers
    setups = [("1 worker", dict(workers=1)), (f"{n} workers", dict(workers=n))]
    ray_note = ""
    if not args.no_ray:
        try:
            import ray

            t = time.perf_counter()
            ray.init(num_cpus=n, include_dashboard=False, log_to_driver=False)
            ray_note = f" (local Ray started in {time.perf_counter() - t:.1f}s, not counted)"
            setups.append((f"Ray, {n} actors", dict(workers=n, backend="ray")))
        except ImportError:
            ray_note = " (Ray not installed: pip install 'memarena[ray]')"

    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"plan: {plan}, {base['episodes']} episodes, actor {base['actor']}")
    print(f"machine: {os.cpu_count()} CPUs, load average {load} before the runs{ray_note}")
    print(f"{'setup':16s}{'wall s':>9s}{'episodes/s':>12s}{'x 1 worker':>12s}{'steady ep/s':>12s}{'x 1 wkr':>10s}"
          f"{'mean ep s':>11s}  status      same rows")
    reference, first_rate, first_steady = None, None, None
    with tempfile.TemporaryDirectory() as tmp:
        for name, extra in setups:
            config = RunConfig(**base, **extra, output=Path(tmp) / name.replace(" ", "_").replace(",", ""))
            stamps: list[float] = []
            t = time.perf_counter()
            summary = run(config, on_row=lambda _s, stamps=stamps: stamps.append(time.perf_counter()))
            wall = time.perf_counter() - t
            steady = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 2 and stamps[-1] > stamps[0] else float("nan")
            rows = results.read_run(summary.run_dir)[0].sort_values("episode_id")
            outcome = rows[["episode_id", "success", "steps"]].values.tolist()
            reference = reference or outcome
            rate = len(rows) / wall
            first_rate = first_rate or rate
            statuses = ",".join(f"{k}:{v}" for k, v in rows["status"].value_counts().items())
            first_steady = first_steady or steady
            print(f"{name:16s}{wall:9.1f}{rate:12.3f}{rate / first_rate:12.2f}{steady:12.3f}{steady / first_steady:10.2f}"
                  f"{rows['wall_time_s'].mean():11.1f}  {statuses:12s}{'yes' if outcome == reference else 'NO'}")
    print(f"load average after: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    if not args.no_ray and "backend" in setups[-1][1]:
        import ray

        ray.shutdown()


if __name__ == "__main__":
    main()
