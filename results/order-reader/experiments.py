"""What the native reader needs to read SeqOfColors' order: one training per recipe, probed on the
held-out orders (docs/reference.md, "Reading an order"). Resumable: a recipe whose row is in
``experiments.csv`` is skipped; a killed training resumes from its saved state.

    python results/order-reader/experiments.py [NAME ...]    # default: every recipe below, in order

Each recipe records the extra episodes it names (``EXTRA``, with ``memarena collect``) if they are not
there yet, trains the native reader with ``memarena train`` (the documented command, one thread) on
the shipped long training set and those into ``results/order-reader/<name>.pt``, and appends its
held-out reads to ``experiments.csv``: per position and for the whole order
(``memarena.reference.mechanism.order_reads``) on the 12 + 12 held-out SeqOfColors3/5-Long episodes
of ``memarena/checkpoints/probe/mikasa-long/``, and the whole probe (every task) as ``memarena probe``
prints it.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
LONG = ROOT / "memarena/checkpoints/train/mikasa-long"
PROBE = ROOT / "memarena/checkpoints/probe/mikasa-long"

# recordings a recipe adds to the shipped training set: name -> (task, episodes, first seed), recorded
# with ``memarena collect --compact`` into data/order-reader/<name>/ (resumable) on seeds after the
# shipped set's 10000-10029, so no probe or protocol seed is among them
EXTRA = {
    "seq3-extra-30": ("SeqOfColors3-Long-VLA-v0", 30, 10030),
}

# name -> (data: the shipped set and EXTRA names, steps, reader options); the recipes measured so far
# (experiments.csv)
RECIPES = {
    "cls-30": ([LONG], 1050, []),
    "positions-30": ([LONG], 1050, ["readout=positions"]),
    "seq3-60": ([LONG, "seq3-extra-30"], 1050, []),
    "positions-60": ([LONG, "seq3-extra-30"], 1050, ["readout=positions"]),
    "positions-60-2x": ([LONG, "seq3-extra-30"], 2100, ["readout=positions"]),
}


def recorded(source: Path | str) -> Path:
    """The directory of one data source, recording an EXTRA set first if it is not complete."""
    if isinstance(source, Path):
        return source
    task, episodes, seed = EXTRA[source]
    out = ROOT / "data" / "order-reader" / source
    if len(list(out.glob("*.npz"))) < episodes:
        subprocess.run([sys.executable, "-m", "memarena", "collect", "--suite", "mikasa-long", "--tasks", task,
                        "--episodes", str(episodes), "--seed-start", str(seed), "--compact", "--output", str(out)],
                       check=True)
    return out


def run(name: str) -> pd.DataFrame:
    from memarena.reference.mechanism import order_reads
    from memarena.reference.probe import probe

    sources, steps, options = RECIPES[name]
    data = [recorded(s) for s in sources]
    # the first recipe is how the shipped reader was made (docs/reference.md): it is read, not retrained
    ckpt = ROOT / "memarena/checkpoints/mikasa-long-native.pt" if name == "cls-30" else HERE / f"{name}.pt"
    if not ckpt.exists():
        cmd = [sys.executable, "-m", "memarena", "train", "--suite", "mikasa-long", "--memory", "native",
               "--output", str(ckpt), "--steps", str(steps)]
        cmd += [a for d in data for a in ("--data", str(d))] + [a for o in options for a in ("--reader-option", o)]
        t0 = time.time()
        subprocess.run(cmd, check=True)
        print(f"{name}: trained in {time.time() - t0:.0f}s", flush=True)
    orders = order_reads("mikasa-long", "native", PROBE, ckpt, tasks=["SeqOfColors3-Long-VLA-v0", "SeqOfColors5-Long-VLA-v0"])
    every = pd.DataFrame(probe("mikasa-long", "native", PROBE, ckpt)["rows"])
    every = every.assign(position="probe")[["task", "memory", "position", "accuracy", "chance", "n_reads"]]
    return pd.concat([orders, every], ignore_index=True).assign(recipe=name, steps=steps, options=" ".join(options),
                                                               data=" + ".join(d.name for d in data))


def main(names: list[str]) -> None:
    out = HERE / "experiments.csv"
    done = set(pd.read_csv(out)["recipe"]) if out.exists() else set()
    for name in names or list(RECIPES):
        if name in done:
            print(f"{name}: already in {out.name} (remove its rows to measure it again)", flush=True)
            continue
        table = run(name)
        table.to_csv(out, mode="a", header=not out.exists(), index=False)
        print(table.to_string(index=False), flush=True)


if __name__ == "__main__":
    from memarena.errors import UnknownName

    for given in sys.argv[1:]:
        if given not in RECIPES:  # before anything records or trains
            print(f"error: {UnknownName('recipe', given, RECIPES)}", file=sys.stderr)
            sys.exit(UnknownName.exit_code)
    main(sys.argv[1:])
