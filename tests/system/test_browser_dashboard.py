"""The dashboard in a real headless Chromium against a real `kneetune serve` (simulator).

Needs Debian's ``chromium`` at /usr/bin/chromium and the ``playwright`` Python package
(never ``playwright install``); skipped with the reason otherwise. The dashboard screenshot
is written to ``tests/artifacts/`` (or ``$KNEETUNE_TEST_ARTIFACTS``).
"""

from __future__ import annotations

import contextlib
import json
import re
import time

import httpx
import pytest

from tests.support.browser import ARTIFACTS, CHROMIUM, require_browser
from tests.support.browser import WEBGL_ARGS as ARGS
from tests.support.serve import PASSWORD, ServerOnly

playwright_api = require_browser()

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


def _watched_page(browser, served, view_3d: bool):
    """A 1440x900 page that collects its errors and any request leaving this machine; without
    ``view_3d`` the embedded viser view is left out (its software WebGL would take most of a
    2-core machine and slow every other test of the module several-fold)."""
    ctx = browser.new_context(viewport={"width": 1440, "height": 900})
    if not view_3d:
        ctx.route(f"http://127.0.0.1:{served.viser_port}/**", lambda route: route.abort())
    pg = ctx.new_page()
    pg.errors = []
    pg.on("pageerror", lambda e: pg.errors.append(str(e)))
    pg.on("console", lambda m: pg.errors.append(m.text) if "Content Security Policy" in m.text else None)
    outside = []
    pg.on("request", lambda r: outside.append(r.url) if not re.match(r"^(https?|wss?)://127\.0\.0\.1[:/]", r.url)
          and not r.url.startswith(("data:", "blob:")) else None)
    pg.outside = outside
    return ctx, pg


@pytest.fixture(scope="module")
def page(browser, served):
    """The therapist's page for the forms (signed in by `test_login`), without the 3D view."""
    ctx, pg = _watched_page(browser, served, view_3d=False)
    yield pg
    ctx.close()


def _api(page, served, path):
    return page.request.get(served.url + path).json()


def _set_exit_theta(page, served, deg, reason):
    g = _api(page, served, "/api/gains")
    csrf = _api(page, served, "/api/auth/me")["csrf_token"]
    r = page.request.put(served.url + "/api/gains", headers={"If-Match": str(g["version"]), "X-CSRF-Token": csrf},
                         data={"schedule": {"state3": {"exit_theta_deg": deg}}, "reason": reason})
    assert r.status == 200, r.text()


class TestThe3dView:
    """What needs the embedded 3D view, on a page of its own that is closed after these tests.

    First in the module: beside the forms' page a software-WebGL page starves on 2 cores.
    """

    @pytest.fixture(scope="class")
    def page_3d(self, browser, served):
        ctx, pg = _watched_page(browser, served, view_3d=True)
        pg.set_default_timeout(90_000)   # software WebGL slows the whole page on a busy 2-core machine
        pg.goto(served.url + "/")
        pg.fill("#login-form [name=username]", "therapist")
        pg.fill("#login-form [name=password]", PASSWORD)
        pg.click("#login-form button[type=submit]")
        pg.wait_for_selector("#dash:not([hidden])")
        yield pg
        ctx.close()

    def test_plots_and_3d_leg_move(self, page_3d, served):
        page_3d.wait_for_function("() => window.__kneetune.stats.batches > 50", timeout=60000, polling=200)
        assert page_3d.evaluate("() => window.__kneetune.buf.knee.length") > 200
        page_3d.wait_for_function("() => document.querySelector('#chip-controller').textContent.includes('running')",
                               polling=200)
        frame = next(f for f in page_3d.frames if f"127.0.0.1:{served.viser_port}" in f.url)
        knee = "() => window.__viserMutable?.nodeRefFromName?.['/body/pelvis/prosthetic/knee']?.quaternion?.toArray()"
        frame.wait_for_function(knee, timeout=60000, polling=250)
        with contextlib.suppress(playwright_api.Error):  # viser's "software WebGL" toast, only without a GPU
            frame.locator("button.mantine-Notification-closeButton").first.dispatch_event("click", timeout=2000)
        seen = {json.dumps(frame.evaluate(knee))}
        deadline = time.monotonic() + 30
        while len(seen) < 3 and time.monotonic() < deadline:  # the prosthetic knee turns
            page_3d.wait_for_timeout(250)
            seen.add(json.dumps(frame.evaluate(knee)))
        assert len(seen) >= 3, seen

    def test_the_view_frames_the_whole_body_beside_the_panel(self, page_3d, served):
        """The head is inside the picture (it was cut off at the top) and viser's panel sits beside the
        body's canvas, not over it."""
        frame = next(f for f in page_3d.frames if f"127.0.0.1:{served.viser_port}" in f.url)
        head = """() => { const m = window.__viserMutable, h = m?.nodeRefFromName?.['/body/pelvis/trunk/head'];
            if (!h || !m.camera || !m.nodeRefFromName['/body/pelvis/trunk'].visible) return null;
            const v = new h.position.constructor(); h.getWorldPosition(v); v.y += 0.1; v.project(m.camera);
            const c = m.canvas.getBoundingClientRect();
            return { x: v.x, y: v.y, right: c.right, width: window.innerWidth }; }"""
        frame.wait_for_function(head, timeout=90000, polling=250)
        at = frame.evaluate(head)
        assert -0.9 < at["x"] < 0.9 and -0.9 < at["y"] < 0.9, at     # the top of the head, inside the view
        assert at["right"] < at["width"] - 8, at                       # the docked panel insets the canvas

    def test_the_simulated_patient_shows_its_falls_body_and_strides(self, page_3d, served):
        """The header's patient chip, the trunk in the 3D view, heel strikes for the gait-cycle plot."""
        page_3d.wait_for_function("() => !document.querySelector('#chip-patient').hidden", timeout=60000, polling=200)
        assert page_3d.locator("#chip-patient").text_content().startswith("Simulated patient")
        frame = next(f for f in page_3d.frames if f"127.0.0.1:{served.viser_port}" in f.url)
        trunk = "() => window.__viserMutable?.nodeRefFromName?.['/body/pelvis/trunk']?.quaternion?.toArray()"
        frame.wait_for_function(trunk, timeout=90000, polling=250)   # software WebGL on a busy machine is slow
        # two heel strides 0.4-3 s apart: what the gait-cycle plot draws against the normative band
        page_3d.wait_for_function("""() => { const h = window.__kneetune.buf.heel;
            return h.some((t, i) => i > 0 && t - h[i - 1] > 0.4 && t - h[i - 1] < 3); }""", timeout=60000, polling=250)

    def test_screenshot_and_offline(self, page_3d, served):
        page_3d.wait_for_function("() => window.__kneetune.buf.heel.length >= 3", timeout=60000, polling=250)
        page_3d.wait_for_timeout(1500)  # let the plots fill the window
        page_3d.screenshot(path=str(ARTIFACTS / "dashboard.png"))
        assert (ARTIFACTS / "dashboard.png").stat().st_size > 20_000
        assert "Cadence" in page_3d.inner_text("#gait-numbers") and "steps/min" in page_3d.inner_text("#gait-numbers")
        small = page_3d.locator("#view3d").bounding_box()
        page_3d.click("#view3d-full")                                   # the 3D view full screen, and back
        full = page_3d.locator("#view3d").bounding_box()
        assert full["width"] >= 1400 and full["height"] >= 850 and small["width"] < 500, (small, full)
        page_3d.keyboard.press("Escape")
        page_3d.wait_for_selector("#view3d-full:has-text('Full screen')")
        assert page_3d.outside == [], "the dashboard must not load anything from outside"
        assert page_3d.errors == []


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


def test_switch_the_impedance_model_needs_a_reason(page, served):
    page.click("#mode-viscimp")
    page.wait_for_selector("#confirm[open]")
    assert page.is_disabled("#confirm-ok")  # no reason yet
    page.fill("#confirm-reason", "compare the models")
    page.click("#confirm-ok")
    page.wait_for_selector("#mode-viscimp[aria-checked=true]")
    assert _api(page, served, "/api/mode")["impedance"] == "viscimp"
    page.wait_for_selector("tr[data-model=neurimp].inactive")    # the table follows once the gains are read again
    page.click("#mode-neurimp")
    page.fill("#confirm-reason", "back")
    page.click("#confirm-ok")
    page.wait_for_selector("#mode-neurimp[aria-checked=true]")
    page.wait_for_selector("#audit-body :text('Impedance model ViscImp → NeurImp')")


def test_a_change_to_the_model_that_does_not_run_says_so_before_it_is_applied(page, served):
    """With NeurImp running, a ViscImp gain can still be edited (for a later switch), and the review says that
    the running model ignores it."""
    assert _api(page, served, "/api/mode")["impedance"] == "neurimp"
    page.locator("input[data-state=state4][data-field=B]").fill("0.1")
    page.click("#btn-review")
    page.wait_for_selector("#confirm[open]")
    assert "— ViscImp gain, not running" in page.inner_text("#confirm-list")
    assert page.inner_text("#confirm-warn") == ("This change is to ViscImp, which does not run: NeurImp runs and "
                                                "ignores it until you switch to ViscImp.")
    page.screenshot(path=str(ARTIFACTS / "dashboard-idle-model.png"))
    page.click("#confirm-cancel")
    page.click("#btn-discard")
    page.locator("input[data-state=state4][data-field=k_i]").fill("0.2")   # the running model's: no warning
    page.click("#btn-review")
    page.wait_for_selector("#confirm[open]")
    assert "not running" not in page.inner_text("#confirm-list") and page.is_hidden("#confirm-warn")
    page.click("#confirm-cancel")
    page.click("#btn-discard")


def test_a_bad_gain_is_named_in_plain_words_and_cannot_be_applied(page, served):
    before = _api(page, served, "/api/gains")
    page.locator("input[data-state=state3][data-field=k_i]").fill("500")
    page.wait_for_selector("#gains-problems:not([hidden])")
    assert "kᵢ in state 3 must be at most 10 Nm/deg; you entered 500" in page.inner_text("#gains-problems")
    cell = page.locator("input[data-state=state3][data-field=k_i]").locator("xpath=..")
    assert "invalid" in cell.get_attribute("class")
    assert page.is_disabled("#btn-review")
    page.locator("input[data-state=state1][data-field=K]").fill("abc")
    assert "“abc” is not a number" in page.inner_text("#gains-problems")
    assert "2 cells to fix" in page.inner_text("#gains-problems")
    page.locator("input[data-state=state1][data-field=K]").fill("1,000")   # a thousands separator in English
    assert "“1,000” is ambiguous" in page.inner_text("#gains-problems")
    page.locator("input[data-state=state3][data-field=k_i]").fill("1.4")   # back to what runs (Table I)
    page.locator("input[data-state=state1][data-field=K]").fill("3.84")
    page.wait_for_selector("#gains-problems", state="hidden")
    assert page.is_disabled("#btn-review")  # nothing left to apply
    assert _api(page, served, "/api/gains") == before


def test_a_decimal_comma_in_an_english_browser(page, served):
    page.locator("input[data-state=state3][data-field=k_i]").fill("0,8")
    page.click("#btn-review")
    page.wait_for_selector("#confirm[open]")
    assert "1.4 → 0.8 Nm/deg" in page.inner_text("#confirm-list")
    assert page.locator("#confirm-checks input").count() == 0   # within x2: no extra confirmation
    page.fill("#confirm-reason", "softer swing")
    page.click("#confirm-ok")
    page.wait_for_selector("#toast:has-text('runs')")
    assert _api(page, served, "/api/gains")["schedule"]["state3"]["k_i"] == 0.8
    assert page.input_value("input[data-state=state3][data-field=k_i]") == "0.8"


def test_a_fivefold_change_asks_an_explicit_confirmation(page, served):
    v = _api(page, served, "/api/gains")["version"]
    page.locator("input[data-state=state3][data-field=k_i]").fill("4")   # 0.8 -> 4: x5
    page.click("#btn-review")
    page.wait_for_selector("#confirm[open]")
    checks = page.inner_text("#confirm-checks")
    assert "kᵢ in state 3 ×5 (more than ×2)" in checks
    page.fill("#confirm-reason", "stiffer swing")
    assert page.is_disabled("#confirm-ok")        # the box is not ticked
    page.check("#confirm-checks input")
    page.click("#confirm-ok")
    page.wait_for_selector(f"#toast:has-text('version {v + 1} runs')")
    assert _api(page, served, "/api/gains")["schedule"]["state3"]["k_i"] == 4
    page.wait_for_selector("#audit-body :text('state 3 intrinsic stiffness (kᵢ) 0.8 → 4 Nm/deg')")


def test_toggle_humrac_needs_a_reason(page, served):
    assert _api(page, served, "/api/mode")["humrac"] is False
    page.wait_for_selector("#chip-humrac:has-text('HuMRAC off')")
    assert page.inner_text("#humrac-status") == "off"
    page.click("label.switch")
    page.wait_for_selector("#confirm[open]")
    assert page.is_disabled("#confirm-ok")
    page.fill("#confirm-reason", "try the adaptive moment")
    page.click("#confirm-ok")
    page.wait_for_selector("#toast:has-text('HuMRAC on')")
    assert _api(page, served, "/api/mode")["humrac"] is True
    assert page.is_checked("#humrac")


def test_humrac_status_says_for_how_much_of_the_stride_it_acts(page, served):
    """With HuMRAC on, the strip gives the share of the last strides it was active, fading and faded (the
    reference invalid), and these agree with the stream's samples; beside the switch: what it does now."""
    assert _api(page, served, "/api/mode")["humrac"] is True
    # ten strides since the switch went on (none of them "off")
    page.wait_for_function("""() => { const t = document.querySelector('#chip-humrac').textContent;
        return /last 10 strides/.test(t) && !/ off /.test(t); }""", timeout=60000, polling=250)
    text = page.inner_text("#chip-humrac")
    shares = {k: int(v) for v, k in [(m.group(2), m.group(1)) for m in
                                      re.finditer(r"(active|fading out|faded: reference invalid) (\d+) %", text)]}
    if not shares:   # one kind alone is named without a share
        kind = re.match(r"HuMRAC (active|fading out|faded: reference invalid) \(", text)
        assert kind, text
        shares = {kind.group(1): 100}
    assert abs(sum(shares.values()) - 100) <= 2, text
    # the share with an invalid reference, from the samples of the last strides in the plot buffer
    invalid = page.evaluate("""() => { const b = window.__kneetune.buf, h = b.heel.filter((t) => t >= b.t[0]);
        let n = 0, bad = 0;
        for (let i = 0; i < b.t.length; i++) {
          if (b.t[i] >= h[0] && b.t[i] < h.at(-1)) { n++; if (b.ref[i] === null) bad++; }
        }
        return n ? 100 * bad / n : null; }""")
    assert invalid is not None
    seen = shares.get("fading out", 0) + shares.get("faded: reference invalid", 0)
    assert abs(seen - invalid) < 20, (text, invalid)
    assert re.fullmatch(r"now (active|fading out|faded: reference invalid)", page.inner_text("#humrac-status"))
    want = "ok" if shares.get("active", 0) >= 90 else "warn"
    assert want in page.get_attribute("#chip-humrac", "class"), text
    page.screenshot(path=str(ARTIFACTS / "dashboard-humrac.png"))


def test_alarms_give_their_rate_per_stride_beside_the_schedules_baseline(page, served):
    """Range-wall and torque-limit events of the running schedule: each line gives its rate per stride and the
    schedule's usual rate, and is raised (not greyed) only where the rate departs from it."""
    page.wait_for_function("""() => [...document.querySelectorAll('#alarm-list li[data-event]')]
        .some((li) => /usual for this schedule/.test(li.textContent))""", timeout=60000, polling=500)
    for li in page.locator("#alarm-list li[data-event]").all():
        text, cls = li.text_content(), li.get_attribute("class") or ""
        if "bad" in cls.split():
            continue
        m = re.search(r"([\d.]+) per stride, usual for this schedule ([\d.]+)", text)
        if not m:
            assert "still being measured" in text or "per stride" not in text, text
            continue
        now, base = float(m.group(1)), float(m.group(2))
        departs = now > 1.5 * base + 0.2 + 0.05   # the shown numbers are rounded to 0.1
        if departs:
            assert "departs" in cls.split(), (text, cls)
        elif now < 1.5 * base + 0.2 - 0.05:
            assert "usual" in cls.split() and "departs" not in cls.split(), (text, cls)
    page.screenshot(path=str(ARTIFACTS / "dashboard-alarm-rates.png"))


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


def test_a_fall_is_in_the_change_logs_timeline_at_its_time(page, served):
    """A fall outside a trial, as the server stores it, sits in the change log between the changes around it
    (the walking patient may fall on its own meanwhile: the rows are told apart by their texts)."""
    from sessions.clinic import Clinic
    from sessions.store import open_store

    _switch_humrac_and_back(page, served, "timeline test: before")
    store = open_store(served.data_dir)
    try:
        Clinic(store).add_safety_event(None, None, "fall", "the simulated patient fell outside a trial "
                                       "(the timeline test's fall)", at=time.time())
    finally:
        store.close()
    _switch_humrac_and_back(page, served, "timeline test: after")
    page.reload()
    page.wait_for_selector("#dash:not([hidden])")
    mine = "#audit-body tr.safety-event[data-kind=fall] td.what[title*=\"the timeline test's fall\"]"
    page.wait_for_selector(mine)
    assert page.inner_text(mine) == "Simulated patient fell (no trial running)"
    rows = page.locator("#audit-body tr")
    texts = [rows.nth(i).inner_text() for i in range(rows.count())]
    titles = [rows.nth(i).locator("td.what").get_attribute("title") or "" for i in range(rows.count())]
    at = next(i for i, t in enumerate(titles) if "the timeline test's fall" in t)
    after = [i for i, t in enumerate(texts) if "timeline test: after" in t]
    before = [i for i, t in enumerate(texts) if "timeline test: before" in t]
    assert len(after) == len(before) == 2 and max(after) < at < min(before), texts   # newest first
    page.locator("#audit-body").scroll_into_view_if_needed()
    page.screenshot(path=str(ARTIFACTS / "dashboard-timeline-fall.png"))


def _switch_humrac_and_back(page, served, reason):
    """Two audited changes: HuMRAC to the other state and back (a switch to the running state is none)."""
    csrf = _api(page, served, "/api/auth/me")["csrf_token"]
    now = _api(page, served, "/api/mode")["humrac"]
    for on in (not now, now):
        r = page.request.put(served.url + "/api/mode", headers={"X-CSRF-Token": csrf},
                             data={"humrac": on, "reason": reason})
        assert r.ok, r.text()


def test_tare_button_confirms_and_shows_the_controllers_answer(page, served):
    page.click("#tare")
    page.click("#confirm-ok")
    # the simulator's segment angles are exact: the controller refuses, with the reason
    page.wait_for_selector("#toast.bad:has-text('not needed for the simulator')")
    assert not page.is_disabled("#tare")


def test_stuck_state_hint_names_the_threshold_not_reached(page, served):
    # state 3 cannot exit with an exit angle of 120 deg; the leg stays in whatever state it does not leave
    _set_exit_theta(page, served, 120, "provoke a stuck state 3")
    try:
        page.wait_for_selector("#stuck-hint:not([hidden])", timeout=40000)
        text = page.inner_text("#stuck-hint")
        m = re.match(r"State (\d) has not exited for (\d+) s: (.*)\.$", text)
        assert m and int(m.group(2)) >= 6, text
        state = int(m.group(1))
        exit_deg = _api(page, served, "/api/gains")["schedule"][f"state{state}"]["exit_theta_deg"]
        if state == 3:
            assert exit_deg == 120
        want = re.escape(f"θ {'<' if state == 4 else '>'} {exit_deg:g}°")
        assert re.search(want, m.group(3)) or f"passed {exit_deg:g}°" in m.group(3), text
        # the exit angle of the state is drawn on the knee plot
        assert page.evaluate("(x) => window.__kneetune.buf.exit.at(-1) === x", exit_deg)
        if state == 3:   # a new exit angle is judged on the peak since the state began, in both directions
            lower, higher = page.evaluate("""async () => {
                const live = await import("/live.js");
                const g = await (await fetch("/api/gains")).json();
                const s = structuredClone(g.schedule);
                s.state3.exit_theta_deg = 20; live.setSchedule(s); const a = live.stuckHint();
                live.setSchedule(g.schedule); return [a, live.stuckHint()]; }""")
            assert "passed 20°" in lower, lower
            assert "needs θ > 120°" in higher and "passed" not in higher, higher
        # a reload counts from the state's real start (the controller says since when), not from the page's
        page.wait_for_function("""() => {
            const m = /for (\\d+) s/.exec(document.querySelector('#stuck-hint').textContent);
            return m && Number(m[1]) >= 10; }""", timeout=30000, polling=250)
        before = int(re.search(r"for (\d+) s", page.inner_text("#stuck-hint")).group(1))
        page.reload()
        page.wait_for_selector("#dash:not([hidden])")
        page.wait_for_selector("#stuck-hint:not([hidden])", timeout=20000)
        after = re.match(r"State (\d) has not exited for (\d+) s", page.inner_text("#stuck-hint"))
        assert after and int(after.group(1)) == state and int(after.group(2)) >= before, (before, after)
    finally:
        _set_exit_theta(page, served, 50, "Table I again")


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
    pg.wait_for_function("() => document.querySelector('input[data-state=state1][data-field=K]')?.value",
                         polling=100)
    assert pg.is_disabled("#humrac") and pg.is_disabled("#tare")
    assert pg.is_disabled("input[data-state=state1][data-field=K]")
    pg.screenshot(path=str(ARTIFACTS / "dashboard-viewer-tablet.png"))
    ctx.close()


def _login(browser, served, name, **kw):
    """A new context (the 3D view left out, sparing the CPU) logged in as ``name``."""
    ctx = browser.new_context(**{"viewport": {"width": 1024, "height": 768}, **kw})
    ctx.route(f"http://127.0.0.1:{served.viser_port}/**", lambda route: route.abort())
    pg = ctx.new_page()
    pg.goto(served.url + "/")
    pg.fill("#login-form [name=username]", name)
    pg.fill("#login-form [name=password]", PASSWORD)
    pg.click("#login-form button[type=submit]")
    pg.wait_for_selector("#dash:not([hidden])")
    return ctx, pg


def test_a_viewer_latches_the_estop_and_a_therapist_resets_it(browser, served, page):
    ctx, pg = _login(browser, served, "viewer")
    pg.wait_for_selector("#estop:not([disabled])")
    pg.click("#estop")
    pg.wait_for_selector("#estop-by:has-text('Latched by viewer')")
    assert pg.is_hidden("#estop-reset") and "A therapist resets it" in pg.inner_text("#estop-banner")
    assert _api(page, served, "/api/status")["safety"]["estop"] is True
    entry = _api(page, served, "/api/audit?action=estop&limit=1")[0]
    assert entry["user"] == "viewer" and entry["new"] is True and entry["applied"]
    th_ctx, th = _login(browser, served, "therapist")
    th.wait_for_selector("#estop-banner:not([hidden]) #estop-by:has-text('Latched by viewer')")  # sees who
    th.click("#estop-reset")
    th.click("#confirm-ok")
    pg.wait_for_selector("#estop-banner", state="hidden")
    th_ctx.close()
    # a low disk, as /api/status reports it once the server measures it: the strip warns
    def low_disk(route):
        resp = route.fetch()
        body = {**resp.json(), "disk": {"free_bytes": 1_500_000_000, "warn_below_bytes": 2_000_000_000,
                                        "trial_min_bytes": 2_000_000_000, "low": True}}
        route.fulfill(response=resp, json=body)
    assert pg.is_hidden("#disk-banner")
    ctx.route("**/api/status", low_disk)
    pg.wait_for_selector("#disk-banner:not([hidden])")
    assert "Disk almost full: 1.5 GB free, a trial needs about 2 GB" in pg.inner_text("#disk-banner")
    ctx.unroute("**/api/status")
    pg.wait_for_selector("#disk-banner", state="hidden")
    # the server stops answering: the button says it cannot stop the knee, and what to do
    ctx.route("**/api/status", lambda route: route.abort())
    pg.wait_for_selector("#estop[disabled]:has-text('E-STOP unavailable')")
    assert "stop button on the knee" in pg.inner_text("#server-banner")
    ctx.unroute("**/api/status")
    pg.wait_for_selector("#estop:not([disabled])")
    assert pg.is_hidden("#server-banner")
    ctx.close()


def test_the_german_ui_has_no_missing_text(browser, served):
    ctx = browser.new_context(viewport={"width": 1366, "height": 768}, locale="de-DE")
    ctx.route(f"http://127.0.0.1:{served.viser_port}/**", lambda route: route.abort())
    pg = ctx.new_page()
    pg.goto(served.url + "/")
    assert pg.inner_text("#login-form button[type=submit]") == "Anmelden"   # the browser's language
    missing = pg.evaluate("""async () => {
        const { CATALOGUES } = await import("/messages.js");
        const out = [];
        const walk = (en, de, path) => {
          for (const [k, v] of Object.entries(en)) {
            if (!(k in de)) out.push(path + k);
            else if (typeof v !== typeof de[k]) out.push(path + k + " (type)");
            else if (typeof v === "object") walk(v, de[k], path + k + ".");
          }
        };
        walk(CATALOGUES.en, CATALOGUES.de, "");
        return out;
    }""")
    assert missing == [], missing
    # no words are written into the pages' HTML (a placeholder such as "–" may be): each comes from the catalogue
    bare = pg.evaluate("""async () => {
        const out = [];
        for (const url of ["/", "/sessions.html"]) {
          const doc = new DOMParser().parseFromString(await (await fetch(url)).text(), "text/html");
          for (const e of doc.body.querySelectorAll("*")) {
            const own = [...e.childNodes].filter((n) => n.nodeType === Node.TEXT_NODE).map((n) => n.textContent)
              .join("").trim();
            if (/\\p{L}/u.test(own) && !e.dataset.t) out.push(`${url} <${e.localName}#${e.id}>: ${own}`);
          }
        }
        return out;
    }""")
    assert bare == [], bare
    pg.fill("#login-form [name=username]", "therapist")
    pg.fill("#login-form [name=password]", PASSWORD)
    pg.click("#login-form button[type=submit]")
    pg.wait_for_selector("#dash:not([hidden])")
    pg.wait_for_function("() => document.querySelector('input[data-state=state3][data-field=k_i]')?.value")
    empty = pg.evaluate("""() => [...document.querySelectorAll('[data-t]')]
        .filter((e) => !e.closest('[hidden]') && e.textContent.trim() === '').map((e) => e.dataset.t)""")
    assert empty == [], empty
    assert "NOT-HALT" in pg.inner_text("#estop") and "Verstärkungsplan" in pg.inner_text(".tuning")
    # 0,5 in a German browser is 0.5, shown as 0,5
    v = _api(pg, served, "/api/gains")["version"]
    pg.locator("input[data-state=state3][data-field=k_i]").fill("0,5")
    pg.click("#btn-review")
    pg.wait_for_selector("#confirm[open]")
    assert "→ 0,5 Nm/deg" in pg.inner_text("#confirm-list")
    pg.fill("#confirm-reason", "weicher")
    # from 4 (the x5 test before) or 1.4 (Table I): a decimal comma in the factor too
    assert re.search(r"kᵢ in Zustand 3 ÷(8|2,8) \(mehr als ÷2\)", pg.inner_text("#confirm-checks"))
    pg.check("#confirm-checks input")
    pg.click("#confirm-ok")
    pg.wait_for_selector(f"#toast:has-text('Version {v + 1} läuft')")
    assert _api(pg, served, "/api/gains")["schedule"]["state3"]["k_i"] == 0.5
    assert pg.input_value("input[data-state=state3][data-field=k_i]") == "0,5"
    pg.screenshot(path=str(ARTIFACTS / "dashboard-de.png"))
    # the language is the account's: chosen in the UI, kept on the server
    pg.select_option("#language", "en")
    pg.wait_for_selector("#estop:has-text('E-STOP')")
    assert _api(pg, served, "/api/auth/me")["user"]["language"] == "en"
    r = pg.request.put(served.url + "/api/auth/me/language", data={"language": ""},
                       headers={"X-CSRF-Token": _api(pg, served, "/api/auth/me")["csrf_token"]})
    assert r.status == 200
    ctx.close()


def test_setup_link_leads_a_newcomer_into_the_dashboard(browser, tmp_path):
    s = ServerOnly(tmp_path, users=False)  # the link is printed by the server process that `serve` starts
    try:
        s.wait_ready()
        link = re.search(r"http://\S+#setup=\S+", s.log()).group(0)
        assert httpx.get(s.url + "/api/auth/setup").json() == {"needed": True}
        pg = browser.new_page()
        pg.goto(s.url + "/")                     # a sign-in tab is open; the link is pasted into it
        pg.wait_for_selector("#login-form:not([hidden])")
        pg.evaluate("() => { window.__sameDocument = true; }")
        pg.goto(link)
        pg.wait_for_selector("#setup-form:not([hidden])")
        assert pg.evaluate("() => window.__sameDocument === true")   # no reload was needed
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
        # the used link, opened again: the sign-in form and why, not a setup form that can only fail
        again = browser.new_page()
        again.goto(link)
        again.wait_for_selector("#setup-used:not([hidden])")
        assert "was used" in again.inner_text("#setup-used") and again.is_hidden("#setup-form")
        assert again.is_visible("#login-form") and "#setup" not in again.url
        again.close()
    finally:
        s.stop()
