"""``index.html`` as a researcher uses it, in headless Chromium: sorting, filtering, searching and
expanding the grid change what is shown; the page loads nothing from the network and reads at the
width of a phone. Desktop and phone screenshots are kept under ``tests/artifacts/report/``."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from report_runs import many_runs

from memarena.report.render import render_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (Debian: apt-get install -y chromium)")
playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright not installed (pip install playwright)")

ARTIFACTS = Path(__file__).resolve().parent / "artifacts" / "report"
PHONE, DESKTOP = (390, 844), (1400, 1000)
PAPER_TABLES = 12


@pytest.fixture(scope="module")
def page_url(tmp_path_factory) -> str:
    root = tmp_path_factory.mktemp("html")
    result = render_report([many_runs(root / "runs")], root / "reports")
    assert result.problems == []
    return (root / "reports" / "index.html").as_uri()


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        # Debian's chromium, never a downloaded build
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
        yield b
        b.close()


def open_page(browser, url: str, size=DESKTOP):
    page = browser.new_page(viewport={"width": size[0], "height": size[1]})
    requests, errors = [], []
    page.on("request", lambda r: requests.append(r.url))
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_function("document.body.dataset.grid === 'ready'", timeout=30_000)
    page.requests, page.errors = requests, errors
    return page


def visible_rows(page) -> list[str]:
    """The labels of the grid rows shown now, top to bottom."""
    return page.eval_on_selector_all("#grid > tbody > tr[data-source]",
                                     "trs => trs.map(tr => tr.querySelector('td.model').innerText.replace(/^[+\\u2212]/, '').trim())")


# the sort keys of one suite's column, top to bottom (a JS function of the suite's name)
SCORES_JS = """suite => {
    const t = document.getElementById("grid");
    const i = Array.from(t.querySelectorAll("thead th")).findIndex(th => th.dataset.suite === suite);
    return Array.from(t.querySelectorAll(":scope > tbody > tr[data-source]")).map(tr => parseFloat(tr.children[i].dataset.order));
}"""


def column_scores(page, suite: str) -> list[float]:
    return page.evaluate(SCORES_JS, suite)


def tier(order: float) -> int:
    """The sort tier of a grid cell's ``data-order`` (memarena.report.page): 0 ranked, 1 unranked, 2 blank."""
    return 0 if order > -500 else 1 if order > -1500 else 2


def tiered(scores: list[float], direction: str) -> bool:
    """Ranked cells first, then unranked, then blanks, each tier in ``direction``."""
    key = [(tier(x), x if direction == "asc" else -x) for x in scores]
    return key == sorted(key)


def test_the_page_loads_nothing_from_the_network_and_opens_on_the_grid(browser, page_url):
    page = open_page(browser, page_url)
    assert page.errors == []
    assert [u for u in page.requests if not u.startswith(("file:", "blob:", "data:"))] == []
    assert page.eval_on_selector("main, body", "b => b.querySelector('section').id") == "leaderboard"
    assert page.locator("table.paper").count() == PAPER_TABLES
    images = page.eval_on_selector_all("figure img", "imgs => imgs.map(i => [i.alt, i.naturalWidth])")
    assert {alt for alt, _ in images} == {"radar", "interfaces", "interfaces_long", "interfaces_late", "robomme_categories"}
    assert all(width > 600 for _, width in images)
    assert page.inner_text("#count") == f"{len(visible_rows(page))} of {len(visible_rows(page))} rows"
    page.close()


def click_header(page, suite: str, direction: str) -> None:
    """Clicks ``suite``'s header and waits until the grid shows that order: DataTables sorts after
    the click returns (a timer), so reading the rows at once can read the order before it."""
    header = f"#grid thead th[data-suite='{suite}']"
    page.click(header)
    page.wait_for_selector(f"{header}.dt-ordering-{direction}", timeout=10_000)
    page.wait_for_function(f"""([suite, direction]) => {{
        const v = ({SCORES_JS})(suite);
        const tier = (x) => (x > -500 ? 0 : x > -1500 ? 1 : 2);
        return v.every((x, k) => k === 0 || tier(v[k - 1]) < tier(x)
                       || (tier(v[k - 1]) === tier(x) && (direction === "asc" ? v[k - 1] <= x : v[k - 1] >= x)));
    }}""", arg=[suite, direction], timeout=10_000)


def test_clicking_a_suite_header_sorts_ranked_rows_first_in_either_direction(browser, page_url):
    page = open_page(browser, page_url)
    click_header(page, "mikasa", "desc")
    scores = column_scores(page, "mikasa")
    assert tiered(scores, "desc")
    rows = visible_rows(page)
    assert rows[0] == "SimpleMemVLA"  # the paper's #1, not the partial 80.0 of a run that lost ShellGame
    ranked = sum(tier(x) == 0 for x in scores)
    assert rows.index("native+reference †") >= ranked and rows.index("GMP") >= ranked  # partial, reference: below
    click_header(page, "mikasa", "asc")
    scores = column_scores(page, "mikasa")
    assert tiered(scores, "asc") and tier(scores[0]) == 0 and tier(scores[-1]) == 2
    assert visible_rows(page).index("native+reference †") >= ranked
    page.close()


def test_filters_and_search_change_the_visible_rows(browser, page_url):
    page = open_page(browser, page_url)
    everything = visible_rows(page)
    page.select_option("#f-source", "reproduced")
    assert sorted(visible_rows(page)) == ["current+reference †", "native+reference †", "retrieval+reference †"]
    page.check("#f-protocol")
    assert "current+reference †" not in visible_rows(page) and len(visible_rows(page)) == 2
    page.uncheck("#f-protocol")
    page.select_option("#f-source", "")
    page.select_option("#f-suite", "robomme")
    shown = visible_rows(page)
    assert 0 < len(shown) < len(everything) and "native+reference †" in shown and "RIPT-VLA" not in shown
    assert page.locator("#grid thead th[data-suite='mikasa']").count() == 0  # the other suites' columns hide
    assert column_scores(page, "robomme") == sorted(column_scores(page, "robomme"), reverse=True)
    page.select_option("#f-suite", "")
    page.select_option("#f-family", "retrieval")
    assert "MemER" in visible_rows(page) and "SimpleMemVLA" not in visible_rows(page)
    page.select_option("#f-family", "")
    page.fill("#q", "mikasa-retrieval")  # a run id: found through the row's details
    assert visible_rows(page) == ["retrieval+reference †"]
    page.fill("#q", "")
    assert sorted(visible_rows(page)) == sorted(everything)  # every filter off: every row back
    page.close()


def test_expanding_a_row_shows_its_protocol_hash_and_configuration(browser, page_url):
    page = open_page(browser, page_url)
    row = page.locator("#grid > tbody > tr[data-source='reproduced']", has_text="native+reference")
    row.locator("button.expand").click()
    detail = page.locator("#grid .detail").inner_text()
    for text in ("protocol hash", "ph-mikasa", "ph-robomme", "mikasa-native", "memory config hash", "mc-native",
                 "partial: 4 of 5 (no counted episode: ShellGame)"):
        assert text in detail
    assert row.locator("button.expand").get_attribute("aria-expanded") == "true"
    row.locator("button.expand").click()
    assert page.locator("#grid .detail").count() == 0
    page.close()


def test_a_run_that_lost_a_task_shows_its_partial_average_and_its_coverage(browser, page_url):
    page = open_page(browser, page_url)
    row = page.locator("#grid > tbody > tr[data-source='reproduced']", has_text="native+reference")
    mikasa_cell = row.locator("td").nth(3 + 2)  # model, memory, source, rmbench, robomme, mikasa
    assert "80.0" in mikasa_cell.inner_text() and "partial" in mikasa_cell.inner_text()
    # beside it the paper's best over the same four tasks: SimpleMemVLA's (83 + 71 + 58 + 59) / 4 = 67.75
    assert "SimpleMemVLA 67.8 on the same" in " ".join(mikasa_cell.inner_text().split())
    assert "few n" in mikasa_cell.inner_text()  # 10 counted episodes a task
    assert row.locator("td.cov small").inner_text() == "88/98 counted · 10 infra"
    assert row.locator("td.cov .bar span.infra").count() == 1
    page.close()


def _screenshot(page, name: str) -> np.ndarray:
    import matplotlib.image

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path))
    return matplotlib.image.imread(path)[..., :3]


def test_the_page_reads_at_the_width_of_a_phone(browser, page_url):
    page = open_page(browser, page_url, PHONE)
    # nothing is cut off: the page itself never scrolls sideways, the grid and wide tables scroll in their box
    assert page.evaluate("document.documentElement.scrollWidth") <= PHONE[0]
    assert page.eval_on_selector("#grid", "t => t.parentElement.scrollWidth > t.parentElement.clientWidth")
    for box in page.query_selector_all(".scroll"):
        assert box.bounding_box()["width"] <= PHONE[0]
    assert page.eval_on_selector("#grid td.model", "td => getComputedStyle(td).position") == "sticky"
    assert page.locator("#f-suite").bounding_box()["x"] + page.locator("#f-suite").bounding_box()["width"] <= PHONE[0]
    # a phone shows one suite's column: it opens on one the runs cover (RoboMME, the first in order), and says so
    assert page.input_value("#f-suite") == "robomme" and page.is_visible("#view-note")
    run = page.locator("#grid > tbody > tr[data-source='reproduced']", has_text="native+reference")
    assert "66.7" in run.locator("td.num").first.inner_text()
    img = _screenshot(page, "phone")
    assert img.shape[:2] == (PHONE[1], PHONE[0]) and (img < 0.95).any(axis=-1).mean() > 0.03
    page.close()


def test_desktop_screenshot_shows_the_grid_with_ranks_and_coverage(browser, page_url):
    page = open_page(browser, page_url, DESKTOP)
    img = _screenshot(page, "desktop")
    assert img.shape[:2] == (DESKTOP[1], DESKTOP[0])

    def share(hex_colour: str) -> float:
        colour = np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)]) / 255.0
        return (np.abs(img - colour) < 0.06).all(axis=-1).mean()
    assert share("#0072B2") > 1e-4, "no rank badge in view"
    assert share("#009E73") > 1e-5 and share("#D55E00") > 1e-6, "no coverage bar in view"
    assert share("#DCECF8") > 1e-3, "the reproduced rows are not highlighted in view"
    page.close()


def test_coverage_and_cost_are_in_view_at_1400_px(browser, page_url):
    page = open_page(browser, page_url, DESKTOP)
    box = page.eval_on_selector("#grid", "t => [t.parentElement.scrollWidth, t.parentElement.clientWidth]")
    assert box[0] <= box[1], "the grid scrolls sideways at 1400 px"
    for header in page.query_selector_all("#grid thead th.cov, #grid thead th.cost"):
        box = header.bounding_box()
        assert box["width"] > 0 and box["x"] + box["width"] <= DESKTOP[0], header.inner_text()
    assert page.is_hidden("#view-note")
    page.close()


def test_a_grid_wider_than_the_window_says_how_to_reach_coverage_and_cost(browser, page_url):
    page = open_page(browser, page_url, (1000, 900))
    assert page.is_visible("#view-note") and "coverage and cost" in page.inner_text("#view-note")
    page.close()


def test_each_row_of_the_committed_report_expands_to_its_own_details(browser):
    committed = Path(__file__).resolve().parents[1] / "reports" / "index.html"
    page = open_page(browser, committed.as_uri())
    ids = page.eval_on_selector_all("#grid > tbody > tr[data-source]", "trs => trs.map(tr => tr.id)")
    assert len(ids) == len(set(ids)) > 50
    for row_id in ids:
        tr = page.locator(f"#grid > tbody > tr[id='{row_id}']")
        tr.locator("button.expand").click()
        shown = page.locator("#grid .detail").inner_text()
        own = page.eval_on_selector(f"template[id='detail-{row_id}']", "t => t.content.textContent")
        assert "".join(shown.split()) == "".join(own.split()), row_id
        tr.locator("button.expand").click()
    by = dict(zip(visible_rows(page), ids))
    details = {name: page.eval_on_selector(f"template[id='detail-{by[name]}']", "t => t.content.textContent")
               for name in ("MemoryVLA", "MemoryVLA++")}
    assert "memoryvla" in details["MemoryVLA"] and "memoryvlapp" not in details["MemoryVLA"]
    assert "compression" in details["MemoryVLA"] and "memoryvlapp" in details["MemoryVLA++"]
    page.close()
