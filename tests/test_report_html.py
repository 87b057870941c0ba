"""``reports/index.html`` as a browser sees it: headless Chromium's DOM and a screenshot."""

from __future__ import annotations

import base64
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from memarena.cards import mikasa
from memarena.episode import EpisodeKey
from memarena.report.render import render_report
from memarena.run.results import EpisodeRow, write_row

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (Debian: apt-get install -y chromium)")

PAPER_TABLES = 12
OURS_BLUE = np.array([0x00, 0x72, 0xB2]) / 255.0  # SimpleMemVLA's colour in the radar
REPRODUCED = np.array([0xD5, 0x5E, 0x00]) / 255.0  # reproduced runs


def chromium(*args: str, profile: Path) -> subprocess.CompletedProcess:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars",
           f"--user-data-dir={profile}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


class DomSummary(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tables, self.images, self.row_classes, self.links = [], [], [], []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self.tables.append(a)
        elif tag == "img":
            self.images.append(a)
        elif tag == "tr":
            self.row_classes.append(a.get("class", ""))
        for key in ("src", "href"):
            if a.get(key):
                self.links.append(a[key])


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("html")
    for task in mikasa.CARD.tasks:
        for i in range(5):
            write_row(root / "runs" / "r1", EpisodeRow(
                run_id="r1", suite="mikasa", task=task.name, category=task.category, episode_index=i, seed=i,
                episode_id=EpisodeKey("mikasa", task.name, i, i).id, policy="native", actor="tiny", success=i < 3, git_sha="feedbeef"))
    result = render_report([root / "runs"], root / "reports")
    assert result.problems == []
    return root / "reports"


def test_dom_has_the_tables_and_embedded_plots(report, tmp_path):
    res = chromium("--dump-dom", (report / "index.html").as_uri(), profile=tmp_path / "profile")
    assert res.returncode == 0, res.stderr[-2000:]
    dom = DomSummary()
    dom.feed(res.stdout)
    paper = [t for t in dom.tables if t.get("class") == "paper"]
    assert len(paper) == PAPER_TABLES
    assert {t["id"] for t in paper} >= {"rmbench", "robomme", "robomme-full", "mikasa", "robomemarena", "libero",
                                         "liberoplus"}
    assert len(dom.tables) > PAPER_TABLES  # leaderboard, recomputation, runs
    assert "reproduced" in dom.row_classes and "reference" in dom.row_classes
    alts = {img.get("alt") for img in dom.images}
    assert {"radar", "robomme_categories"} <= alts
    for img in dom.images:
        head, _, data = img["src"].partition(",")
        assert head == "data:image/png;base64"
        png = base64.b64decode(data)
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert not [link for link in dom.links if link.startswith(("http:", "https:", "//"))], "must be self-contained"
    assert "native+tiny" in res.stdout and "SimpleMemVLA" in res.stdout


def test_screenshot_shows_the_radar(report, tmp_path):
    shot = tmp_path / "index.png"
    res = chromium("--window-size=1400,1500", f"--screenshot={shot}", (report / "index.html").as_uri(),
                   profile=tmp_path / "profile")
    assert res.returncode == 0 and shot.exists(), res.stderr[-2000:]
    import matplotlib.image

    img = matplotlib.image.imread(shot)[..., :3]
    assert img.shape[:2] == (1500, 1400)
    non_white = (img < 0.95).any(axis=-1).mean()
    assert non_white > 0.03, f"screenshot is (almost) blank: {non_white:.3%} non-white pixels"

    def share(colour):
        return (np.abs(img - colour) < 0.06).all(axis=-1).mean()
    assert share(OURS_BLUE) > 1e-4, "the radar's SimpleMemVLA line is not visible"
    assert share(REPRODUCED) > 1e-5, "the reproduced run is not highlighted in view"
