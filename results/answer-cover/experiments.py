"""RememberColor9-Long with a training set that shows every answer (docs/reference.md, "Every answer
in the training set"). Resumable: recordings, trainings, ``probe.csv`` and runs already there are
kept (remove ``probe.csv`` to probe again).

    python results/answer-cover/experiments.py    # from the repository's root

The shipped long training set (``memarena/checkpoints/train/mikasa-long/``, seeds 10000-10029 per
task) never shows RememberColor9-Long's colour 6, and its held-out probe set shows neither colour 1
nor 6 (and colours 0, 5 and 7 once each). This script

1. copies both sets under ``data/cover/`` and adds, with ``memarena collect --cover``, the seeds that
   show each answer at least 3 times (training) and twice (probe): 6 training and 10 probe episodes
   (7 of them RememberColor9-Long), kept in ``extra/`` (copied in first, so the collection finds
   them there and records nothing);
2. trains native, retrieval, compression and symbolic-gt (the interfaces whose shipped readers read
   the other colours; the recurrent state's and the current frame's read none) on the covered
   training set with the shipped readers' command (1050 steps, seed 0, one thread) into
   ``results/answer-cover/mikasa-long-<memory>.pt``;
3. probes the shipped and the covered readers on the covered probe set's RememberColor9-Long
   episodes, split by answer (``probe.csv``);
4. runs the covered readers on the protocol's 20 RememberColor9-Long episodes through the runner
   (``runs.csv``, the stored comparison's form) and prints them beside the stored comparison's rows
   of the shipped readers.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
SUITE, TASK = "mikasa-long", "RememberColor9-Long-VLA-v0"
MEMORIES = ("native", "retrieval", "compression", "symbolic-gt")
NEW = (1, 6)  # the colours the shipped probe set never shows (6: nor the training set)
SIX = (2, 3, 11)  # the protocol's RememberColor9-Long episodes whose answer is colour 6 (read at reset)
TASKS = ",".join(["RememberColor3-Long-VLA-v0", "RememberColor5-Long-VLA-v0", TASK, "SeqOfColors3-Long-VLA-v0",
                  "SeqOfColors5-Long-VLA-v0", "BunchOfColors3-Long-VLA-v0", "BunchOfColors5-Long-VLA-v0"])
# (shipped set, copy, episodes per task of the shipped set, its first seed, --cover)
SETS = {"train": (ROOT / "memarena/checkpoints/train/mikasa-long", ROOT / "data/cover/train", 30, 10_000, 3),
        "probe": (ROOT / "memarena/checkpoints/probe/mikasa-long", ROOT / "data/cover/probe", 12, 20_000, 2)}


def covered(name: str) -> Path:
    shipped, out, episodes, seed, cover = SETS[name]
    out.mkdir(parents=True, exist_ok=True)
    for f in [*shipped.glob("*.npz"), *(HERE / "extra" / name).glob("*.npz")]:
        if not (out / f.name).exists():
            shutil.copy(f, out / f.name)
    subprocess.run([sys.executable, "-m", "memarena", "collect", "--suite", SUITE, "--tasks", TASKS, "--episodes",
                    str(episodes), "--seed-start", str(seed), "--cover", str(cover), "--compact", "--output", str(out)],
                   check=True)
    return out


def trained(memory: str, data: Path) -> Path:
    ckpt = HERE / f"mikasa-long-{memory}.pt"
    if not ckpt.exists():
        t0 = time.time()
        subprocess.run([sys.executable, "-m", "memarena", "train", "--suite", SUITE, "--memory", memory, "--data",
                        str(data), "--output", str(ckpt), "--steps", "1050"], check=True)
        print(f"{memory}: trained in {time.time() - t0:.0f}s", flush=True)
    return ckpt


def probe_table(probe_data: Path | list[Path], memories: tuple[str, ...] = MEMORIES) -> pd.DataFrame:
    """Accuracy of each reader's reads on the RememberColor9-Long probe episodes, by answer."""
    from memarena.checkpoints import shipped_checkpoint
    from memarena.reference.probe import reads

    out = []
    for memory in memories:
        for reader, ckpt in (("shipped", shipped_checkpoint(SUITE, memory)), ("covered", HERE / f"mikasa-long-{memory}.pt")):
            found, loaded, _ = reads(SUITE, memory, probe_data, ckpt, tasks=[TASK])
            groups = [(f"colour {c}", lambda v, c=c: v == c) for c in NEW]
            groups += [("the other colours", lambda v: v not in NEW), ("all", lambda v: True)]
            for answers, keep in groups:
                rec = [r for r in found if keep(int(r.true[0]))]
                out.append({"memory": memory, "reader": reader, "answers": answers,
                            "episodes": len({r.episode for r in rec}), "n_reads": len(rec),
                            "accuracy": sum(r.correct for r in rec) / len(rec) if rec else float("nan"),
                            "checkpoint_sha256": loaded.sha256[:16], "config_hash": loaded.meta.get("config_hash", "")})
    return pd.DataFrame(out)


def closed_loop() -> pd.DataFrame:
    from memarena.reference.comparison import run_rows, store
    from memarena.run.results import load_runs

    # from the repository's root, with the readers' folder as the documented commands name it (the
    # rows record the checkpoint path given, and a resumed run must be given the same)
    os.chdir(ROOT)
    dirs = run_rows(list(MEMORIES), (TASK,), 20, Path("results/runs"), SUITE, checkpoints=Path("results/answer-cover"))
    store(load_runs(dirs).rows, None, HERE)
    return pd.read_csv(HERE / "runs.csv")


def side_by_side(runs: pd.DataFrame) -> pd.DataFrame:
    """First-answer success on the 20 protocol episodes, the stored comparison's shipped readers beside
    the covered ones; of the three episodes whose answer the shipped training set never shows
    (``SIX``), how many each solves on its first answer and how often its answer changed in them."""
    from memarena.report.comparison import _first_answer, comparison_table, label

    stored = pd.read_csv(ROOT / "results/comparison-long/runs.csv")
    stored = stored[(stored["task"] == TASK) & stored["policy"].isin(MEMORIES + ("symbolic",))]
    rows = []
    for reader, table in (("shipped", stored), ("covered", runs)):
        summary = comparison_table(table)
        labelled = table.assign(interface=table.apply(label, axis=1))
        for _, r in summary[summary["task"] != "mean"].iterrows():
            mine = labelled[labelled["interface"] == r["interface"]]
            six = mine["episode_index"].isin(SIX)
            rows.append({"interface": r["interface"], "reader": reader, "n": int(r["n"]),
                         "first_success": r["first_success"], "first_ci": f"[{r['first_ci_low']:.0%}, {r['first_ci_high']:.0%}]",
                         "colour_6_solved": _first_answer(mine[six])["first_successes"],
                         "colour_6_answer_changes": int(mine[six]["answer_changes"].sum()),
                         "others_solved": _first_answer(mine[~six])["first_successes"]})
    return pd.DataFrame(rows).sort_values(["interface", "reader"], ascending=[True, False])


def main() -> None:
    train_dir, probe_dir = covered("train"), covered("probe")
    for memory in MEMORIES:
        trained(memory, train_dir)
    if not (HERE / "probe.csv").exists():  # kept once written: remove it to probe again
        probe_table(probe_dir).to_csv(HERE / "probe.csv", index=False)
    print(pd.read_csv(HERE / "probe.csv").to_string(index=False), flush=True)
    print(side_by_side(closed_loop()).to_string(index=False), flush=True)


if __name__ == "__main__":
    main()
