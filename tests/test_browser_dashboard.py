"""The dashboard in a real headless Chromium against a real `kneetune serve` (simulator).

Needs Debian's ``chromium`` at /usr/bin/chromium and the ``playwright`` Python package
(never ``playwright install``); skipped with the reason otherwise. The dashboard screenshot
is written to ``tests/artifacts/`` (or ``$KNEETUNE_TEST_ARTIFACTS``).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import time
from pathlib import Path

import httpx
import pytest

from tests.dashboard_server import PASSWORD, ServerOnly, serving

CHROMIUM = os.environ.get("KNEETUNE_CHROMIUM", "/usr/bin/chromium")
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
ARTIFACTS = Path(os.environ.get("KNEETUNE_TEST_ARTIFACTS", Path(__file__).parent / "artifacts"))

playwright_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed "
                                     "(pip install -e '.[test]')")
if not (os.path.exists(CHROMIUM) or shutil.which(CHROMIUM)):
    pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium)", allow_module_level=True)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    with serving(tmp_path_factory.mktemp("serve")) as s:
        yield s


@pytest.fixture(scope="module")
def page(browser, served):
    ctx = browser.new_context(viewport={"width": 1440, "height": 900})
    pg = ctx.new_page()
    pg.errors = []
    pg.on("pageerror", lambda e: pg.errors.append(str(e)))
    pg.on("console", lambda m: pg.errors.append(m.text) if "Content Security Policy" in m.text else None)
    outside = []
    pg.on("request", lambda r: outside.append(r.url) if not re.match(r"^(https?|wss?)://127\.0\.0\.1[:/]", r.url)
          and not r.url.startswith(("data:", "blob:")) else None)
    pg.outside = outside
    yield pg
    ctx.close()


def _api(page, served, path):
    return page.request.get(served.url + path).json()


def test_login(page, served):
    page.goto(served.url + "/")
    page.fill("#login-form [name=username]", "therapist")
    page.fill("#login-form [name=password]", "wrong password")
    page.click("#login-form button[type=submit]")
    page.wait_for_selector("#login-form .form-error:not([hidden])")
    assert "wrong name or password" in page.inner_text("#login-form .form-error")
    page.fill("#login-form [name=password]", PASSWORD)
    page.click("#login-form button[type=submit]")
    page.wait_for_selector("#dash:not([hidden])")
    assert page.inner_text("#who-name") == "therapist"
    page.wait_for_timeout(300)
    assert page.errors == []


def test_plots_and_3d_leg_move(page, served):
    page.wait_for_function("() => window.__kneetune.stats.batches > 50", timeout=15000, polling=200)
    assert page.evaluate("() => window.__kneetune.buf.knee.length") > 200
    page.wait_for_function("() => document.querySelector('#chip-controller').textContent.includes('running')",
                           polling=200)
    frame = next(f for f in page.frames if f"127.0.0.1:{served.viser_port}" in f.url)
    knee = "() => window.__viserMutable?.nodeRefFromName?.['/body/pelvis/prosthetic/knee']?.quaternion?.toArray()"
    frame.wait_for_function(knee, timeout=30000, polling=250)
    with contextlib.suppress(playwright_api.Error):  # viser's "software WebGL" toast, only without a GPU
        frame.locator("button.mantine-Notification-closeButton").first.dispatch_event("click", timeout=2000)
    seen = {json.dumps(frame.evaluate(knee))}
    deadline = time.monotonic() + 30
    while len(seen) < 3 and time.monotonic() < deadline:  # the prosthetic knee turns
        page.wait_for_timeout(250)
        seen.add(json.dumps(frame.evaluate(knee)))
    assert len(seen) >= 3, seen


def test_the_simulated_patient_shows_its_falls_body_and_strides(page, served):
    """The header's patient chip, the trunk in the 3D view, heel strikes for the gait-cycle plot."""
    page.wait_for_function("() => !document.querySelector('#chip-patient').hidden", timeout=15000, polling=200)
    assert page.locator("#chip-patient").text_content().startswith("Simulated patient")
    frame = next(f for f in page.frames if f"127.0.0.1:{served.viser_port}" in f.url)
    trunk = "() => window.__viserMutable?.nodeRefFromName?.['/body/pelvis/trunk']?.quaternion?.toArray()"
    frame.wait_for_function(trunk, timeout=30000, polling=250)
    # two heel strides 0.4-3 s apart: what the gait-cycle plot draws against the normative band
    page.wait_for_function("""() => { const h = window.__kneetune.buf.heel;
        return h.some((t, i) => i > 0 && t - h[i - 1] > 0.4 && t - h[i - 1] < 3); }""", timeout=30000, polling=250)


def test_change_a_gain(page, served):
    v = _api(page, served, "/api/gains")["version"]
    cell = page.locator("input[data-state=state2][data-field=K]")
    cell.fill("2.5")
    assert "changed" in cell.locator("xpath=..").get_attribute("class")
    assert "1 change not applied" in page.inner_text("#edit-summary")
    page.click("#btn-review")
    page.wait_for_selector("#confirm[open]")
    assert "2.09 → 2.5" in page.inner_text("#confirm-list")
    page.fill("#confirm-reason", "more push-off")
    page.click("#confirm-ok")
    page.wait_for_selector(f"#toast:has-text('version {v + 1} runs')")
    g = _api(page, served, "/api/gains")
    assert g["version"] == v + 1 and g["schedule"]["state2"]["K"] == 2.5
    page.wait_for_selector("#audit-body :text('more push-off')")


def test_undo_the_last_change_and_load_the_defaults(page, served):
    v = _api(page, served, "/api/gains")["version"]
    page.click("#btn-undo")
    page.wait_for_selector("#confirm[open]")
    assert "2.5 → 2.09" in page.inner_text("#confirm-list")
    page.click("#confirm-ok")
    page.wait_for_selector(f"#toast:has-text('version {v + 1} runs')")
    assert _api(page, served, "/api/gains")["schedule"]["state2"]["K"] == 2.09
    page.locator("input[data-state=state3][data-field=b_i]").fill("0.3")
    page.click("#btn-defaults")  # back to Table I in the table, nothing sent
    assert page.input_value("input[data-state=state3][data-field=b_i]") == "0.04"
    assert "No changes" in page.inner_text("#edit-summary")
    assert _api(page, served, "/api/gains")["version"] == v + 1


def test_switch_the_impedance_model(page, served):
    page.click("#mode-viscimp")
    page.wait_for_selector("#confirm[open]")
    page.click("#confirm-ok")
    page.wait_for_selector("#mode-viscimp[aria-checked=true]")
    assert _api(page, served, "/api/mode")["impedance"] == "viscimp"
    assert "inactive" in page.locator("tr[data-model=neurimp]").first.get_attribute("class")
    page.click("#mode-neurimp")
    page.click("#confirm-ok")
    page.wait_for_selector("#mode-neurimp[aria-checked=true]")


def test_a_bad_gain_shows_the_422_and_changes_nothing(page, served):
    before = _api(page, served, "/api/gains")
    page.locator("input[data-state=state1][data-field=K]").fill("99")
    page.click("#btn-review")
    page.click("#confirm-ok")
    page.wait_for_selector("#gains-problems:not([hidden])")
    text = page.inner_text("#gains-problems")
    assert "nothing was applied" in text and "state1.K = 99" in text and "<= 10" in text
    cell = page.locator("input[data-state=state1][data-field=K]").locator("xpath=..")
    assert "invalid" in cell.get_attribute("class")
    assert _api(page, served, "/api/gains") == before
    page.click("#btn-discard")
    assert page.locator("#gains-problems").is_hidden()


def test_toggle_humrac(page, served):
    assert _api(page, served, "/api/mode")["humrac"] is False
    page.click("label.switch")
    page.wait_for_selector("#toast:has-text('HuMRAC on')")
    assert _api(page, served, "/api/mode")["humrac"] is True
    assert page.is_checked("#humrac")


def test_estop_shows_the_alarm_and_resets(page, served):
    page.click("#estop")
    page.wait_for_selector("#estop-banner:not([hidden])")
    page.wait_for_selector("#alarm-list :text('E-stop latched')")
    assert _api(page, served, "/api/status")["safety"]["estop"] is True
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard-estop.png"))
    page.click("#estop-reset")
    page.click("#confirm-ok")
    page.wait_for_selector("#estop-banner", state="hidden")


def test_tare_button_confirms_and_shows_the_controllers_answer(page, served):
    page.click("#tare")
    page.click("#confirm-ok")
    # the simulator's segment angles are exact: the controller refuses, with the reason
    page.wait_for_selector("#toast.bad:has-text('not needed for the simulator')")
    assert not page.is_disabled("#tare")


def test_screenshot_and_offline(page, served):
    page.wait_for_function("() => window.__kneetune.buf.heel.length >= 3", timeout=15000, polling=250)
    page.wait_for_timeout(1500)  # let the plots fill the window
    page.screenshot(path=str(ARTIFACTS / "dashboard.png"))
    assert (ARTIFACTS / "dashboard.png").stat().st_size > 20_000
    assert page.outside == [], "the dashboard must not load anything from outside"
    assert page.errors == []


def test_api_docs_work_offline(page, served):
    page.goto(served.url + "/docs")
    page.wait_for_selector(".swagger-ui .info .title:has-text('kneetune')")
    page.wait_for_selector(".opblock-summary-path:has-text('/api/gains')")
    assert page.outside == []


def test_viewer_is_read_only(browser, served):
    ctx = browser.new_context(viewport={"width": 1024, "height": 768})  # a tablet
    ctx.route(f"http://127.0.0.1:{served.viser_port}/**", lambda route: route.abort())  # spare the CPU
    pg = ctx.new_page()
    pg.goto(served.url + "/")
    pg.fill("#login-form [name=username]", "viewer")
    pg.fill("#login-form [name=password]", PASSWORD)
    pg.click("#login-form button[type=submit]")
    pg.wait_for_selector("#readonly-banner:not([hidden])")
    pg.wait_for_function("() => document.querySelector('input[data-state=state1][data-field=K]').value !== ''",
                         polling=100)
    assert pg.is_disabled("#estop") and pg.is_disabled("#humrac") and pg.is_disabled("#tare")
    assert pg.is_disabled("input[data-state=state1][data-field=K]")
    pg.screenshot(path=str(ARTIFACTS / "dashboard-viewer-tablet.png"))
    ctx.close()


def test_setup_link_leads_a_newcomer_into_the_dashboard(browser, tmp_path):
    s = ServerOnly(tmp_path, users=False)  # the link is printed by the server process that `serve` starts
    try:
        s.wait_ready()
        link = re.search(r"http://\S+#setup=\S+", s.log()).group(0)
        assert httpx.get(s.url + "/api/auth/setup").json() == {"needed": True}
        pg = browser.new_page()
        pg.goto(link)
        pg.fill("#setup-form [name=username]", "anna")
        pg.fill("#setup-form [name=password]", "a long password")
        pg.click("#setup-form button[type=submit]")
        pg.wait_for_selector("#dash:not([hidden])")
        assert pg.inner_text("#who-role") == "admin" and "#setup" not in pg.url
        pg.wait_for_selector("#accounts:not([hidden]) #users-body :text('anna')")
        pg.fill("#user-form [name=name]", "bert")
        pg.select_option("#user-form [name=role]", "therapist")
        pg.fill("#user-form [name=password]", "another long one")
        pg.click("#user-form button[type=submit]")
        pg.wait_for_selector("#users-body :text('bert')")
        assert [u["role"] for u in pg.request.get(s.url + "/api/users").json() if u["name"] == "bert"] == ["therapist"]
        pg.close()
        assert httpx.get(s.url + "/api/auth/setup").json() == {"needed": False}
    finally:
        s.stop()
