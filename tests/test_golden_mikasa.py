"""The same episode keys give the same rows: real MIKASA-Robo episodes against stored golden rows.

``data/golden_mikasa.json`` holds, for fixed keys through every built-in memory interface (the
reference actor reading native, retrieval, compression, recurrent and symbolic-gt contexts, the
oracle, and a history intervention), the outcome, cost and identity columns of each row, and the
sha256 of every array two recorded training episodes hold. A refactor or a faster path must leave
all of them unchanged; a change that is meant to move them re-makes the file and says why.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

pytestmark = [
    pytest.mark.mikasa,
    pytest.mark.sim,
    pytest.mark.skipif(importlib.util.find_spec("mani_skill") is None or importlib.util.find_spec("mikasa_robo_suite") is None
                       or importlib.util.find_spec("torch") is None,
                       reason="mani_skill / mikasa-robo-suite / torch not installed (bash scripts/setup.sh installs them)"),
]

GOLDEN = json.loads((Path(__file__).parent / "data" / "golden_mikasa.json").read_text())
COLUMNS = sorted(GOLDEN["rows"][0])
CASES = [
    dict(suite="mikasa", policy="native", tasks=("RememberColor3-VLA-v0", "InterceptMedium-VLA-v0"), episodes=2),
    dict(suite="mikasa", policy="retrieval", tasks=("RememberColor5-VLA-v0",), episodes=1),
    dict(suite="mikasa", policy="compression", tasks=("RememberColor3-VLA-v0",), episodes=1),
    dict(suite="mikasa", policy="recurrent", tasks=("RememberColor3-VLA-v0",), episodes=1),
    dict(suite="mikasa", policy="symbolic-gt", tasks=("RememberColor9-VLA-v0",), episodes=1),
    dict(suite="mikasa", policy="current", actor="oracle", tasks=("RememberColor3-VLA-v0",), episodes=1),
    dict(suite="mikasa", policy="native", actor="reference", intervention="mask:0-0.3s", tasks=("RememberColor3-VLA-v0",),
         episodes=1),
]


def _plain(v):
    return v.item() if hasattr(v, "item") else v


def test_every_interface_gives_the_golden_rows(tmp_path):
    from memarena.run import results
    from memarena.run.runner import RunConfig, run

    got = []
    for case in CASES:
        summary = run(RunConfig(output=tmp_path, **case))
        rows = results.load_runs([summary.run_dir]).rows.sort_values("episode_id")
        got += [{c: _plain(r[c]) for c in COLUMNS} for r in rows.to_dict("records")]
    assert [(r["run_id"], r["episode_id"]) for r in got] == [(r["run_id"], r["episode_id"]) for r in GOLDEN["rows"]]
    for mine, gold in zip(got, GOLDEN["rows"]):
        # the env's info is the golden one; the actor's record of its answers came later, beside it
        info = json.loads(mine["info"])
        acted = info.pop("actor", None)
        assert info == json.loads(gold["info"])
        mine, gold = ({c: v for c, v in r.items() if c != "info"} for r in (mine, gold))
        assert mine == gold, {c: (mine[c], gold[c]) for c in mine if mine[c] != gold[c]}
        if mine["actor"] == "reference" and mine["episode_id"].startswith("RememberColor"):
            assert acted["answer_reads"] >= 1 and acted["answer_changes"] >= 0
        else:  # the oracle reads no answer; Intercept's latent is continuous
            assert acted is None


def test_recorded_training_episodes_are_the_golden_arrays(tmp_path):
    from memarena.reference.collect import collect

    files = collect("mikasa", ["RememberColor3-VLA-v0"], 2, tmp_path, seed_start=10_000, log=lambda m: None)
    got = {}
    for f in files:
        with np.load(f) as z:
            got[f.name] = {k: hashlib.sha256(np.ascontiguousarray(z[k]).tobytes()).hexdigest()[:16] for k in sorted(z.files)}
    assert got == GOLDEN["collect"]


def write_golden(path: Path = Path(__file__).parent / "data" / "golden_mikasa.json") -> None:
    """Re-makes the golden file from this code (``python tests/test_golden_mikasa.py``); only for a
    change that is meant to move rows, and say which and why."""
    import tempfile

    from memarena.reference.collect import collect
    from memarena.run import results
    from memarena.run.runner import RunConfig, run

    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for case in CASES:
            summary = run(RunConfig(output=Path(tmp), **case))
            frame = results.load_runs([summary.run_dir]).rows.sort_values("episode_id")
            rows += [{c: _plain(r[c]) for c in COLUMNS} for r in frame.to_dict("records")]
        files = collect("mikasa", ["RememberColor3-VLA-v0"], 2, Path(tmp) / "collect", seed_start=10_000,
                        log=lambda m: None)
        hashes = {}
        for f in files:
            with np.load(f) as z:
                hashes[f.name] = {k: hashlib.sha256(np.ascontiguousarray(z[k]).tobytes()).hexdigest()[:16]
                                  for k in sorted(z.files)}
    path.write_text(json.dumps({"rows": rows, "collect": hashes}, indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    write_golden()
