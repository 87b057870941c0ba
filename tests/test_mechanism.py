"""The mechanism measurements behind the comparisons (:mod:`memarena.reference.mechanism`).

Retrieval's coverage is checked on recordings laid out as a ``mikasa-long`` recording is (the
samples of the 2 fps stream and the decisions every 8 steps), with cue spans as the MIKASA envs draw
them; the probe decay on the shipped held-out episodes and readers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from memarena.reference.mechanism import cue_spans, probe_decay, retrieval_coverage

SHIPPED = Path(__file__).resolve().parents[1] / "memarena" / "checkpoints"


def _recording(path: Path, task: str, cue: int, empty: int, steps: int, latent, start: int | None = None) -> Path:
    """A recorded episode of ``task`` as ``memarena collect --suite mikasa-long`` lays it out (with
    ``start``, as ``mikasa-late`` records it: the cue on steps ``[start, cue)``)."""
    kept = sorted(set(range(0, steps + 1, 10)) | set(range(0, steps + 1, 8)))
    n = len(kept)
    state = {"cue_steps_per_env": cue, "empty_steps_per_env": empty}
    state = json.dumps({"state": state if start is None else state | {"cue_start_per_env": start}})
    meta = {"suite": "mikasa-long", "task": task, "episode_index": 0, "seed": 10000, "instruction": "remember",
            "motion": "oracle", "success": True, "steps": steps}
    file = path / f"{task.replace('/', '_')}__00000__10000.npz"
    np.savez_compressed(file, history=np.zeros((n, 8, 8, 3), np.uint8), wrist=np.zeros((n, 8, 8, 3), np.uint8),
                        proprio=np.zeros((n, 7), np.float32), steps=np.asarray(kept, np.int64),
                        t=np.asarray(kept, np.float32) / 20.0, latent=np.asarray([latent] * n),
                        privileged=np.asarray([state] * n), meta=np.asarray(json.dumps(meta)))
    return file


def test_a_sequence_shows_each_colour_for_an_equal_share_of_the_cue(tmp_path):
    from memarena.reference.collect import load_episode

    ep = load_episode(_recording(tmp_path, "SeqOfColors3-Long-VLA-v0", cue=30, empty=300, steps=400, latent=[1, 2, 3]))
    assert cue_spans(ep) == [(0, 10), (10, 20), (20, 30)]
    rc = load_episode(_recording(tmp_path, "RememberColor3-Long-VLA-v0", cue=40, empty=300, steps=400, latent=1))
    assert cue_spans(rc) == [(0, 40)]


def test_uniform_picks_lose_a_sequence_of_short_cues_once_the_stream_outgrows_them(tmp_path):
    """Three 10-step colours are samples 0, 1, 2. The 8 uniform picks round(linspace(0, n-1, 8)) hold
    all three while n <= 9 samples (decision steps 32..88), and miss sample 1 or 2 after that: 8 of
    the 38 decisions (steps 32, 40, ..., 328) of the delay."""
    _recording(tmp_path, "SeqOfColors3-Long-VLA-v0", cue=30, empty=300, steps=400, latent=[1, 2, 3])
    row = retrieval_coverage(tmp_path, "mikasa-long").iloc[0]
    assert row["decisions"] == 38 and row["episodes"] == 1
    assert row["covered"] == pytest.approx(8 / 38)


def test_uniform_picks_always_hold_a_cue_at_the_start(tmp_path):
    """Frame 0 is always a pick, so a cue shown from step 0 is never lost, however long the delay."""
    _recording(tmp_path, "RememberColor3-Long-VLA-v0", cue=10, empty=500, steps=600, latent=2)
    row = retrieval_coverage(tmp_path, "mikasa-long").iloc[0]
    assert row["covered"] == 1.0 and row["cue_frames"] == 1.0 and row["decisions"] == 62  # steps 16, 24, ..., 504


def test_on_the_real_held_out_episodes_retrieval_misses_a_colour_of_short_sequences_and_never_a_cue_at_the_start():
    """The stored coverage table is what the shipped probe episodes give. RememberColor3-Long: every
    decision holds the cue. SeqOfColors3-Long: a colour shown for 13 steps falls between the picks
    at most decisions, one shown for 50 or more never does."""
    import pandas as pd

    data = SHIPPED / "probe" / "mikasa-long"
    got = retrieval_coverage(data, "mikasa-long")
    stored = pd.read_csv(SHIPPED.parents[1] / "results" / "comparison-long" / "retrieval_coverage.csv")
    pd.testing.assert_frame_equal(got.reset_index(drop=True), stored, check_exact=False, rtol=1e-9)
    by_task = got.set_index("task")["covered"]
    assert by_task["RememberColor3-Long-VLA-v0"] == 1.0 and by_task["SeqOfColors3-Long-VLA-v0"] < 0.9
    short = retrieval_coverage([data / "SeqOfColors3-Long-VLA-v0__00009__20009.npz"], "mikasa-long").iloc[0]
    long_ = retrieval_coverage([data / "SeqOfColors3-Long-VLA-v0__00011__20011.npz"], "mikasa-long").iloc[0]
    assert short["covered"] < 0.5 and long_["covered"] == 1.0


def test_probe_decay_bins_every_read_of_the_probe_by_time_since_the_cue():
    from memarena.reference.probe import probe

    data, tasks = SHIPPED / "probe" / "mikasa", ["RememberColor3-VLA-v0"]
    decay = probe_decay("mikasa", "native", data, bins_s=(0, 0.25, 0.5), tasks=tasks)
    whole = probe("mikasa", "native", data, tasks=tasks)["rows"][0]
    assert list(decay["bin"]) == ["0-0.25s", "0.25-0.5s", ">=0.5s"][: len(decay)]
    assert decay["n_reads"].sum() == whole["n_reads"]
    pooled = (decay["accuracy"] * decay["n_reads"]).sum() / decay["n_reads"].sum()
    assert pooled == pytest.approx(whole["accuracy"])


def test_a_ball_centroid_moves_by_fractions_of_a_pixel_and_is_nan_out_of_view():
    from memarena.reference.mechanism import ball_centroids

    frames = np.full((6, 16, 16, 3), (200, 120, 80), np.uint8)  # wood
    frames[:, 12, 12] = (230, 30, 30)  # a static red mark, in view in every frame: not the ball
    frames[1, 4, 4:6] = (230, 30, 30)  # the ball, 2 px wide: centroid x = 4.5
    frames[2, 4, 6] = (230, 30, 30)
    cent = ball_centroids(frames)
    assert np.isnan(cent[0]).all()
    np.testing.assert_allclose(cent[1], [4.5, 4.0])
    np.testing.assert_allclose(cent[2], [6.0, 4.0])


def test_the_launch_velocity_is_in_two_true_positions_but_not_resolved_by_a_decisions_pixels():
    """InterceptMedium on the shipped held-out episodes: two true positions a decision (8 steps) apart
    fix the launch velocity within its 0.03 m/s tolerance; the ball's 64x64 pixels, ~2 px moving
    ~1 px per step, do not. The stored table is this measurement."""
    import pandas as pd

    from memarena.reference.mechanism import ball_reads

    got = ball_reads(SHIPPED / "probe" / "mikasa")
    at8 = got[got["steps_apart"] == 8].set_index("from")
    assert at8.loc["positions", "accuracy"] == 1.0 and at8.loc["positions", "episodes"] == 6
    assert at8.loc["pixels", "rmse"] > 0.03 > at8.loc["positions", "rmse"]
    stored = pd.read_csv(SHIPPED.parents[1] / "results" / "comparison" / "ball_reads.csv")
    pd.testing.assert_frame_equal(got.reset_index(drop=True), stored, check_exact=False, rtol=1e-9)


def test_a_late_cue_is_lost_by_the_uniform_picks_once_the_stream_outgrows_it(tmp_path):
    """A 10-step cue on steps [150, 160) (after a lead of 150 steps) is sample 15 alone; 8 uniform picks
    over n samples hold it only where round(linspace(0, n-1, 8)) lands on 15: at a share of the
    decisions, and more often with 16 or 32 picks, while the cue at step 0 of the same task is always held."""
    task = "late/RememberColor3-Long-VLA-v0"
    _recording(tmp_path, task, cue=160, empty=300, steps=600, latent=2, start=150)
    from memarena.reference.collect import load_episode

    assert cue_spans(load_episode(next(tmp_path.glob("*.npz")))) == [(150, 160)]
    covered = {k: retrieval_coverage(tmp_path, "mikasa-late", k=k).iloc[0]["covered"] for k in (8, 16, 32)}
    assert 0 < covered[8] < covered[16] < covered[32] < 1.0
    (at0 := tmp_path / "at0").mkdir()
    _recording(at0, task, cue=10, empty=300, steps=450, latent=2)  # the same cue at step 0, no lead
    assert retrieval_coverage(at0, "mikasa-late", k=8).iloc[0]["covered"] == 1.0


@pytest.mark.parametrize("recipe", ["cls-30", "positions-60"])
def test_the_stored_order_reads_of_a_recipe_are_what_order_reads_gives_on_its_reader(recipe):
    """``results/order-reader/experiments.csv``: per position of SeqOfColors3-Long's order and for the
    whole order, on the held-out episodes, as its reader reads them. The first recipe is the shipped
    long native reader; ``positions-60`` (position tokens, 30 more recorded orders) is kept beside it."""
    import pandas as pd

    from memarena.reference.mechanism import order_reads

    task = "SeqOfColors3-Long-VLA-v0"
    here = SHIPPED.parents[1] / "results" / "order-reader"
    reader = SHIPPED / "mikasa-long-native.pt" if recipe == "cls-30" else here / f"{recipe}.pt"
    got = order_reads("mikasa-long", "native", SHIPPED / "probe" / "mikasa-long", reader, tasks=[task])
    assert list(got["position"]) == ["1", "2", "3", "all"]
    stored = pd.read_csv(here / "experiments.csv", dtype={"position": str})
    stored = stored[(stored["recipe"] == recipe) & (stored["task"] == task) & (stored["position"] != "probe")]
    pd.testing.assert_frame_equal(got.reset_index(drop=True), stored[list(got.columns)].reset_index(drop=True),
                                  check_exact=False, rtol=1e-9)
    assert got.set_index("position").loc["all", "accuracy"] <= got["accuracy"].iloc[:3].min()  # an order needs every colour


def test_docs_quote_every_stored_order_reader_recipe():
    """docs/reference.md ("Reading an order") prints each recipe's row of
    ``results/order-reader/experiments.csv``: per position, the whole order, and RememberColor9-Long's probe."""
    import pandas as pd

    root = SHIPPED.parents[1]
    stored = pd.read_csv(root / "results" / "order-reader" / "experiments.csv", dtype={"position": str})
    doc = (root / "docs" / "reference.md").read_text()

    def pct(x: float) -> str:
        return f"{100 * x:.1f}".removesuffix(".0")

    for recipe, g in stored.groupby("recipe", sort=False):
        cells = []
        for task in ("SeqOfColors3-Long-VLA-v0", "SeqOfColors5-Long-VLA-v0"):
            t = g[g["task"] == task].set_index("position")["accuracy"]
            positions = [p for p in t.index if p.isdigit()]
            cells += [" / ".join(f"{100 * t[p]:.0f}" for p in positions) + "%", pct(t["all"]) + "%"]
        rc9 = g[(g["task"] == "RememberColor9-Long-VLA-v0") & (g["position"] == "probe")]["accuracy"].iloc[0]
        row = " | ".join(cells + [f"{100 * rc9:.0f}%"]) + " |"
        assert any(line.startswith(f"| `{recipe}`") and line.endswith(row) for line in doc.splitlines()), (recipe, row)


def test_the_order_reader_script_refuses_an_unknown_recipe_before_it_records_or_trains():
    """A misspelt recipe gets the known ones, with a suggestion, and exit status 2; one already measured
    is said to be there and is not measured again."""
    import subprocess
    import sys

    script = SHIPPED.parents[1] / "results" / "order-reader" / "experiments.py"
    bad = subprocess.run([sys.executable, str(script), "positons-60"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "Did you mean 'positions-60'" in bad.stderr and bad.stdout == ""
    done = subprocess.run([sys.executable, str(script), "cls-30"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout == "cls-30: already in experiments.csv (remove its rows to measure it again)\n"
