"""The dashboard in a real headless Chromium (Debian's /usr/bin/chromium driven by Playwright for Python), against
a real uvicorn on a free loopback port with a temporary SQLite store.

- ``test_simulated_mission_through_the_page``: the whole stack in the simulator (scenario 2, the real tools,
  detector and diffusion planners, the zenoh link and the onboard NMPC): the instruction typed into the page,
  the mission watched to its end, plan and state checked on the page, a screenshot saved.
- ``test_token_dialog_submit_and_abort``: the page's own mechanics (token dialog, submit, plan table, abort)
  on the server's small stand-in tools, which finish in milliseconds.

Install the browser with ``scripts/install-browser.sh``; without it these tests skip and say so.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import httpx
import pytest

from server.app import create_app
from server.dashboard import mount_dashboard
from tests.server.conftest import TOKEN, RunningServer, free_port, make_settings

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = Path(os.environ.get("AD_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
AUTH = {"Authorization": f"Bearer {TOKEN}"}
WEIGHTS = [REPO / "tools" / "weights" / "offline_detector.pt",
           *(REPO / "planners" / "weights" / f"{n}.pt" for n in ("topview", "fpv"))]
SCREENSHOT_COPY = REPO / "docs" / "img" / "dashboard.png"

if not CHROMIUM.exists():
    pytest.skip(f"no Chromium at {CHROMIUM}: run scripts/install-browser.sh (Debian's chromium + Playwright)",
                allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright for Python is not installed: run "
                                                             "scripts/install-browser.sh")


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser):
    ctx = browser.new_context(viewport={"width": 1440, "height": 1000}, device_scale_factor=1)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.errors = errors
    yield pg
    ctx.close()


def _wait_status(page, until: tuple[str, ...], timeout_s: float) -> str:
    """Wait until the page's mission badge shows one of ``until``; returns it."""
    page.wait_for_function("(until) => until.includes(document.getElementById('mission-status').textContent)",
                           arg=list(until), timeout=timeout_s * 1000, polling=250)
    return page.text_content("#mission-status")


def _plan_targets(page) -> list[str]:
    return page.eval_on_selector_all("#plan-body tr[data-leg]", "rows => rows.map(r => r.cells[1].textContent)")


def test_token_dialog_submit_and_abort(tmp_path, page):
    from tests.server.fakes import FAKE_TOOLS, FakeContext

    ctx = FakeContext()
    app = create_app(make_settings(tmp_path), tools=FAKE_TOOLS, context=ctx)
    mount_dashboard(app)
    with RunningServer(app, free_port()) as srv:
        # no token: the page asks for one, and the feed comes up once it is given
        page.goto(srv.url + "/")
        page.wait_for_selector("#token-dialog:not([hidden])", timeout=10_000)
        assert page.text_content("#conn") == "offline"
        page.fill("#token-input", TOKEN)
        page.click("#token-form button[type=submit]")
        page.wait_for_function("document.getElementById('conn').textContent === 'live'", timeout=10_000)
        page.wait_for_function("document.getElementById('st-mode').textContent === 'hover'", timeout=10_000)
        assert page.text_content("#drone-id") == "drone0"
        assert page.evaluate("sessionStorage.getItem('agentic-diffusion.token')") == TOKEN

        page.fill("#instruction", "find the drawer and the blue box")
        page.click("#submit")
        assert _wait_status(page, ("succeeded", "failed", "aborted"), 20) == "succeeded"
        page.wait_for_function("document.querySelectorAll('#plan-body tr[data-leg]').length === 2", timeout=10_000)
        assert _plan_targets(page) == ["drawer", "blue box"]
        assert page.is_disabled("#abort")

        # a long flight, aborted from the page
        ctx.leg_time_s = 30.0
        page.fill("#instruction", "find the blue box")
        page.press("#instruction", "Enter")
        _wait_status(page, ("running",), 10)
        page.wait_for_function("!document.getElementById('abort').disabled", timeout=5_000)
        page.wait_for_function("document.getElementById('progress-text').textContent.includes('leg 1')",
                               timeout=10_000)
        page.click("#abort")
        assert _wait_status(page, ("aborted", "succeeded", "failed"), 10) == "aborted"
        missions = httpx.get(f"{srv.url}/missions", headers=AUTH).json()["missions"]
        assert [m["status"] for m in missions] == ["aborted", "succeeded"]
        assert ctx.abort_event.is_set()
        page.close()  # close the live feed before the server stops
    assert page.errors == [], page.errors


needs_weights = pytest.mark.skipif(
    not all(p.exists() for p in WEIGHTS),
    reason="trained weights not present: need " + ", ".join(str(p.relative_to(REPO)) for p in WEIGHTS))


@needs_weights
@pytest.mark.timeout(240)
def test_simulated_mission_through_the_page(tmp_path, page):
    t0 = time.monotonic()
    app = create_app(make_settings(tmp_path, scenario="scenario2", seed=0, workers=2))
    mount_dashboard(app)
    with RunningServer(app, free_port()) as srv:
        # the token arrives in the address, and leaves it at once
        page.goto(f"{srv.url}/?token={TOKEN}")
        page.wait_for_function("document.getElementById('conn').textContent === 'live'", timeout=30_000)
        assert "token" not in page.url
        assert page.text_content("#world").startswith("scenario2")
        page.wait_for_function("document.getElementById('st-mode').textContent !== '–'", timeout=30_000)

        page.fill("#instruction", "find the drawer and the blue box")
        page.select_option("#agent", "offline")
        page.click("#submit")
        _wait_status(page, ("running", "succeeded", "failed"), 30)
        status = _wait_status(page, ("succeeded", "failed", "aborted", "interrupted"), 170 - (time.monotonic() - t0))

        mission_id = page.text_content("#mission-id")
        rest = httpx.get(f"{srv.url}/missions/{mission_id}", headers=AUTH, timeout=30).json()
        assert status == rest["status"]
        # the plan on the page is the plan the server stored, leg for leg, in the order flown
        page.wait_for_function("document.querySelectorAll('#plan-body tr[data-leg]').length > 0", timeout=10_000)
        assert rest["plan"] is not None, rest["reply"] or rest["error"]
        assert _plan_targets(page) == [leg["target"] for leg in rest["plan"]["legs"]]
        assert sorted(_plan_targets(page)) == ["blue box", "drawer"]
        # live state: the drone's position and watchdog mode reached the page
        pos = [float(v) for v in page.text_content("#st-pos").split(",")]
        assert len(pos) == 3 and all(abs(v) < 5 for v in pos)
        assert page.text_content("#st-mode") not in ("", "–")
        assert page.text_content("#st-link") == "ok"
        # both camera views were drawn, and the event log shows the agent's tool calls
        assert page.evaluate("document.getElementById('top-canvas').toDataURL().length") > 10_000
        assert page.evaluate("document.getElementById('fpv-canvas').toDataURL().length") > 10_000
        log = page.text_content("#events")
        for tool in ("observe", "select_views", "ground", "plan_mission", "execute_mission"):
            assert tool in log, tool
        # the onboard watchdog's transitions came over the live feed (take-off, leg tracking, hover)
        assert "watchdog transition" in log and "takeoff → hover" in log, log[-2000:]
        page.wait_for_timeout(500)  # let the last images settle before the picture
        shot = tmp_path / "dashboard.png"
        page.screenshot(path=str(shot), full_page=True)
        if os.environ.get("AD_UPDATE_DOCS_IMAGES"):  # refresh the README picture only when asked
            SCREENSHOT_COPY.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shot, SCREENSHOT_COPY)
        page.close()
    assert page.errors == [], page.errors
    assert status == "succeeded", f"mission {status}: {rest['reply'] or rest['error']}"
