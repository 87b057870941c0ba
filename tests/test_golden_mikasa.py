"""The same episode keys give the same rows: real MIKASA-Robo episodes against stored golden rows.

``data/golden_mikasa.json`` holds, for fixed keys through every built-in memory interface (the
reference actor reading native, retrieval, compression, recurrent and symbolic-gt contexts, the
oracle, and a history intervention), the outcome, cost and identity columns of each row, and the
sha256 of every array two recorded training episodes hold. A refactor or a faster path must leave
all of them unchanged; a change that is meant to move them re-makes the file and says why.

The simulator is deterministic on one machine, but not across processors: the same code gives rows
that differ in their last bits, and through the arm's continuous actions in trajectories, on another
CPU. So the file holds one *variant* per kind of machine it was recorded on (``machine`` is
:func:`memarena.provenance.cpu`, or null where it was not recorded). This machine's rows must equal
one variant exactly; on a machine that was recorded, a mismatch fails with the differences; on a
machine that matches no variant and was never recorded, the test is skipped and says how to record it
from code known to give the same rows (``python tests/test_golden_mikasa.py`` adds this machine).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from sims import NEEDS_MIKASA, installed

pytestmark = [
    *NEEDS_MIKASA,
    pytest.mark.skipif(not installed("torch"), reason="torch not installed (bash scripts/setup.sh installs it)"),
]

GOLDEN_PATH = Path(__file__).parent / "data" / "golden_mikasa.json"
VARIANTS = json.loads(GOLDEN_PATH.read_text())["variants"]
COLUMNS = sorted(VARIANTS[0]["rows"][0])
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


def _machine() -> str:
    from memarena import provenance

    return provenance.cpu()


def _check(got, key: str, same) -> None:
    """Passes when ``got`` equals some variant's ``key`` (``same(got, golden)`` raises on a difference);
    fails with the differences where this machine was recorded; skips on an unrecorded machine."""
    problems = {}
    for v in VARIANTS:
        try:
            same(got, v[key])
            return
        except AssertionError as exc:
            problems[v.get("machine")] = exc
    mine = _machine()
    if mine in problems:
        raise problems[mine]
    recorded = ", ".join(str(v.get("machine") or f"an unrecorded machine ({v.get('recorded', '?')})") for v in VARIANTS)
    pytest.skip(f"this machine ({mine}) matches none of the golden variants, recorded on {recorded}; floating-point "
                "results differ between processors. From code known to give the golden rows elsewhere, "
                "`python tests/test_golden_mikasa.py` records this machine's variant")


def _without_actor(info: str) -> tuple[dict, dict | None]:
    d = json.loads(info)
    return d, d.pop("actor", None)


def _same_rows(got: list[dict], golden: list[dict]) -> None:
    assert [(r["run_id"], r["episode_id"]) for r in got] == [(r["run_id"], r["episode_id"]) for r in golden]
    for mine, gold in zip(got, golden):
        # the env's info is the golden one; the actor's record of its answers came later, beside it
        info, acted = _without_actor(mine["info"])
        assert info == _without_actor(gold["info"])[0], (mine["episode_id"], info, gold["info"])
        mine_, gold_ = ({c: v for c, v in r.items() if c != "info"} for r in (mine, gold))
        assert mine_ == gold_, {c: (mine_[c], gold_[c]) for c in mine_ if mine_[c] != gold_[c]}
        if mine["actor"] == "reference" and mine["episode_id"].startswith("RememberColor"):
            assert acted["answer_reads"] >= 1 and acted["answer_changes"] >= 0
        else:  # the oracle reads no answer; Intercept's latent is continuous
            assert acted is None


def _same_hashes(got: dict, golden: dict) -> None:
    assert got == golden


def golden_rows(output: Path) -> list[dict]:
    from memarena.run import results
    from memarena.run.runner import RunConfig, run

    rows = []
    for case in CASES:
        summary = run(RunConfig(output=output, **case))
        frame = results.load_runs([summary.run_dir]).rows.sort_values("episode_id")
        rows += [{c: _plain(r[c]) for c in COLUMNS} for r in frame.to_dict("records")]
    return rows


def golden_hashes(output: Path) -> dict:
    from memarena.reference.collect import collect

    files = collect("mikasa", ["RememberColor3-VLA-v0"], 2, output, seed_start=10_000, log=lambda m: None)
    got = {}
    for f in files:
        with np.load(f) as z:
            got[f.name] = {k: hashlib.sha256(np.ascontiguousarray(z[k]).tobytes()).hexdigest()[:16] for k in sorted(z.files)}
    return got


def test_every_interface_gives_the_golden_rows(tmp_path):
    _check(golden_rows(tmp_path), "rows", _same_rows)


def test_recorded_training_episodes_are_the_golden_arrays(tmp_path):
    _check(golden_hashes(tmp_path), "collect", _same_hashes)


def test_golden_variants_are_one_set_of_episodes_one_per_recorded_machine():
    """Every variant holds the same keys and recorded files; their columns may differ, as machines do."""
    ids = [[(r["run_id"], r["episode_id"]) for r in v["rows"]] for v in VARIANTS]
    assert all(i == ids[0] for i in ids) and all(sorted(v["collect"]) == sorted(VARIANTS[0]["collect"]) for v in VARIANTS)
    machines = [v.get("machine") for v in VARIANTS if v.get("machine")]
    assert len(machines) == len(set(machines)), "one variant per recorded machine"


def write_golden(path: Path = GOLDEN_PATH) -> None:
    """Records this machine's variant from this code (``python tests/test_golden_mikasa.py``),
    replacing an earlier one of the same machine. For a new machine, run it on code that gives the
    golden rows on a recorded one; for a change that is meant to move rows, re-make every variant
    and say which rows moved and why."""
    import datetime as dt
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        rows = golden_rows(Path(tmp))
        hashes = golden_hashes(Path(tmp) / "collect")
    for r in rows:  # the actor's record of its answers is checked on its own, not stored
        info, _ = _without_actor(r["info"])
        r["info"] = json.dumps(info, sort_keys=True)
    mine = _machine()
    variants = [v for v in VARIANTS if v.get("machine") != mine]
    variants.append({"machine": mine, "recorded": dt.date.today().isoformat(), "rows": rows, "collect": hashes})
    path.write_text(json.dumps({"variants": variants}, indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    write_golden()


def test_a_mismatch_fails_on_a_recorded_machine_and_is_skipped_on_an_unrecorded_one(monkeypatch):
    import sys

    here = sys.modules[__name__]
    monkeypatch.setattr(here, "VARIANTS", [{"machine": "cpu A", "x": 1}, {"machine": None, "recorded": "then", "x": 2}])

    def same(got, gold):
        assert got == gold, (got, gold)

    monkeypatch.setattr(here, "_machine", lambda: "cpu A")
    _check(1, "x", same)
    _check(2, "x", same)  # any variant may match, whichever machine this is
    with pytest.raises(AssertionError, match=r"\(3, 1\)"):  # the recorded machine's own variant decides
        _check(3, "x", same)
    monkeypatch.setattr(here, "_machine", lambda: "cpu B")
    with pytest.raises(pytest.skip.Exception, match="cpu B.*matches none.*cpu A, an unrecorded machine \\(then\\)"):
        _check(3, "x", same)
