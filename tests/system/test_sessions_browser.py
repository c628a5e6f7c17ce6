"""The sessions page in a real headless Chromium against a real `kneetune serve`: subject, blinded session,
two walks with the timer, the touch questionnaire with an item flagged, the report with progress; then the
safety strip's e-stop latching mid-trial, the runner and the trial table showing it, a gain change during
the trial confirmed and marked, an early stop that leaves the step due until the trial is accepted.

Needs Debian's ``chromium`` and the ``playwright`` package (as the dashboard's browser test); skipped
with the reason otherwise. Screenshots go to ``tests/artifacts/``.
"""

from __future__ import annotations

import json
import re

import pytest

from tests.support.browser import ARGS, ARTIFACTS, CHROMIUM, require_browser
from tests.support.serve import PASSWORD

playwright_api = require_browser()

pytestmark = pytest.mark.slow

PROTOCOL = {"id": "browser", "version": 1, "title": "One condition, 1 s per mode (browser test)",
            "familiarisation": [], "familiarisation_min_s": 0, "mode_min_s": 1.0,
            "conditions": [{"label": "2", "modes": ["neurimp", "neurimp+humrac"]}]}
LONG = {"id": "long", "version": 1, "title": "One condition, 2 min per mode (browser test)",
        "familiarisation": [], "familiarisation_min_s": 0, "mode_min_s": 120.0,
        "conditions": [{"label": "1", "modes": ["viscimp", "neurimp"]}]}


@pytest.fixture(scope="module")
def served_data_dir(tmp_path_factory):
    data = tmp_path_factory.mktemp("serve")
    (data / "protocols").mkdir()
    for p in (PROTOCOL, LONG):
        (data / "protocols" / f"{p['id']}.json").write_text(json.dumps(p))
    return data


@pytest.fixture(scope="module")
def context(served):
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        ctx = browser.new_context(viewport={"width": 1280, "height": 900})
        ctx.route(f"http://127.0.0.1:{served.viser_port}/**", lambda route: route.abort())  # spare the CPU
        ctx.errors, ctx.outside = [], []
        yield ctx
        browser.close()


@pytest.fixture(scope="module")
def page(context, served):
    page = context.new_page()
    page.on("pageerror", lambda e: context.errors.append(str(e)))
    page.on("request", lambda r: context.outside.append(r.url)
            if not re.match(r"^(https?|wss?)://127\.0\.0\.1[:/]", r.url)
            and not r.url.startswith(("data:", "blob:")) else None)
    page.goto(served.url + "/")
    page.fill("#login-form [name=username]", "therapist")
    page.fill("#login-form [name=password]", PASSWORD)
    page.click("#login-form button[type=submit]")
    page.wait_for_selector("#dash:not([hidden])")
    page.click("#nav-sessions")
    page.wait_for_url("**/sessions.html")
    page.click("#subject-new summary")
    page.fill("#subject-form [name=code]", "B07")
    page.fill("#subject-form [name=height_m]", "1,80")      # a decimal comma
    page.fill("#subject-form [name=mass_kg]", "82")
    page.fill("#subject-form [name=amputation_level]", "transfemoral")
    page.click("#subject-form button[type=submit]")
    page.wait_for_selector("#sessions-card:not([hidden]) >> text=B07")
    assert "1.80 m" in page.inner_text("#subject-facts")
    return page


def _new_session(page, protocol, blinded=False):
    page.click("#sessions-card details summary")
    page.select_option("#protocol-select", protocol)
    if blinded:
        page.check("#session-form [name=blinded]")
    page.click("#session-form button[type=submit]")
    page.wait_for_selector("#run-card:not([hidden])")


def test_sessions_page_runs_a_blinded_session(page, context):
    _new_session(page, "browser", blinded=True)
    for _ in range(2):
        page.click("#now-card button:has-text('Start trial')")
        page.wait_for_selector("#now-card .timer")
        assert "do not tell the subject" in page.inner_text("#now-card")
        page.wait_for_selector("#now-card :text('Minimum time reached')", timeout=15000)
        page.click("#now-card button:has-text('Stop trial')")
        page.wait_for_selector("#now-card :text('Next:')", timeout=15000)
    page.click("#now-card button:has-text('Open questionnaire')")
    page.wait_for_selector("#q-overlay:not([hidden])")
    text = page.inner_text("#q-items")
    assert "the first mode" in text and "NeurImp" not in text
    page.click("[data-item=B] button[data-value='1']")
    page.click("[data-item=C] button[data-value='4']")
    page.click("#q-form button[type=submit]")                 # A1, A2 and D are missing
    page.wait_for_selector("[data-item=A1].bad")
    assert "Question A1 needs an answer" in page.inner_text("[data-item=A1] .q-problem")
    assert page.inner_text("#q-form .form-error") == "3 answers to fix"
    assert page.is_visible("#estop")                          # the strip stays above the questionnaire
    page.click("[data-item=A1] button[data-value='3']")
    assert page.inner_text("#q-form .form-error") == "2 answers to fix"   # counts down as they are answered
    page.click("[data-item=A2] button[data-value='2']")
    page.click("[data-item=D] button[data-value='second']")
    assert page.is_hidden("#q-form .form-error")
    page.click("#q-form button[type=submit]")
    page.wait_for_selector("#q-overlay", state="hidden")
    page.wait_for_selector("#now-card :text('Protocol complete')")
    assert [h.inner_text() for h in page.query_selector_all("#trial-head th")][:5] == \
        ["Trial", "Condition / slot", "Mode", "Status", "Duration"]
    page.click("#report-build")
    page.wait_for_selector("#report-links a:has-text('Report (PDF)')", timeout=60000)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "sessions.png"), full_page=True)
    assert len(page.query_selector_all("#trial-body tr")) == 2
    page.click("#now-card button:has-text('Close session')")   # asks first
    page.wait_for_selector("#confirm[open]")
    assert "No more trials" in page.inner_text("#confirm")
    page.click("#confirm-ok")
    page.wait_for_selector("#now-card :text('Closed')")
    assert context.errors == [] and context.outside == []


def test_a_session_ends_early_with_a_reason_and_says_what_stays_not_done(page, context):
    """For a tired patient: end the session before its steps are done, with a reason; the dialog names the
    steps left and the mode the knee keeps running; the page then says the session ended early."""
    _new_session(page, "browser")
    page.click("#end-early")
    page.wait_for_selector("#confirm[open]")
    text = page.inner_text("#confirm")
    assert "Steps 1, 2, 3 are not done" in text and "the knee keeps running" in text, text
    assert page.is_disabled("#confirm-ok")          # a reason first
    page.fill("#confirm-reason", "the patient is tired")
    page.screenshot(path=str(ARTIFACTS / "sessions-end-early.png"))
    page.click("#confirm-ok")
    page.wait_for_selector("#now-card :text('Session ended early: steps 1, 2, 3 not done.')")
    assert page.query_selector("#end-early") is None
    assert context.errors == []


def test_closing_offers_to_return_to_the_mode_the_session_started_with(page, context, served):
    """After the last condition's mode the therapist chooses: keep it, or return to the session's first mode."""
    csrf = page.request.get(served.url + "/api/auth/me").json()["csrf_token"]
    r = page.request.put(served.url + "/api/mode", headers={"X-CSRF-Token": csrf},
                         data={"impedance": "viscimp", "humrac": False, "reason": "browser test: a known start"})
    assert r.ok, r.text()
    _new_session(page, "browser")
    page.click("#now-card button:has-text('Start trial')")            # step 1 runs NeurImp
    page.wait_for_selector("#now-card :text('Minimum time reached')", timeout=15000)
    page.click("#now-card button:has-text('Stop trial')")
    page.wait_for_selector("#now-card :text('Next:')", timeout=15000)
    assert page.request.get(served.url + "/api/mode").json()["impedance"] == "neurimp"
    page.click("#end-early")
    page.wait_for_selector("#confirm[open]")
    text = page.inner_text("#confirm")
    assert "The knee runs NeurImp now; the session started with ViscImp" in text, text
    assert page.inner_text("#confirm-return") == "Close, return to ViscImp"
    assert page.inner_text("#confirm-ok") == "Close, keep NeurImp"
    page.fill("#confirm-reason", "the patient is tired")
    page.screenshot(path=str(ARTIFACTS / "sessions-close-return.png"))
    page.click("#confirm-return")
    page.wait_for_selector("#now-card :text('Session ended early')")
    mode = page.request.get(served.url + "/api/mode").json()
    assert (mode["impedance"], mode["humrac"]) == ("viscimp", False)
    entry = page.request.get(served.url + "/api/audit?action=impedance").json()[0]
    assert entry["new"] == "viscimp" and "closed: back to the mode it started with" in entry["reason"], entry
    assert context.errors == []


def test_the_sessions_page_fits_the_window_and_signs_out(context, served):
    """At 1440 px the page is no wider than the window (the language menu stayed inside), and it has a sign-out."""
    own = context.browser.new_context(viewport={"width": 1440, "height": 900})   # its own login, signed out below
    own.route(f"http://127.0.0.1:{served.viser_port}/**", lambda route: route.abort())
    pg = own.new_page()
    pg.goto(served.url + "/")
    pg.fill("#login-form [name=username]", "therapist")
    pg.fill("#login-form [name=password]", PASSWORD)
    pg.click("#login-form button[type=submit]")
    pg.wait_for_selector("#dash:not([hidden])")
    pg.goto(served.url + "/sessions.html")
    pg.wait_for_selector("#who-name:not(:empty)")
    assert pg.evaluate("() => document.documentElement.scrollWidth") <= pg.viewport_size["width"]
    box = pg.locator("#language").bounding_box()
    assert box["x"] + box["width"] <= pg.viewport_size["width"] and box["width"] < 200, box
    pg.click("#logout")
    pg.wait_for_selector("#login-form:not([hidden])")
    assert pg.request.get(served.url + "/api/auth/me").status == 401
    own.close()


def test_estop_mid_trial_is_shown_marked_and_leaves_the_step_due(page, context, served):
    _new_session(page, "long")
    page.click("#now-card button:has-text('Start trial')")
    page.wait_for_selector("#now-card .timer")
    trial_id = int(re.search(r"#(\d+)", page.inner_text("#trial-body tr:last-child")).group(1))
    page.wait_for_selector(f"#chip-trial:has-text('Recording trial {trial_id}')")
    # a gain change on the dashboard during the trial asks first and is marked on the trial
    dash = context.new_page()
    dash.goto(served.url + "/")
    dash.wait_for_selector(f"#chip-trial:has-text('Recording trial {trial_id}')")
    dash.wait_for_function("() => document.querySelector('input[data-state=state2][data-field=K]')?.value")
    dash.locator("input[data-state=state2][data-field=K]").fill("2,2")
    dash.click("#btn-review")
    dash.wait_for_selector("#confirm[open]")
    assert f"Trial {trial_id} is recording" in dash.inner_text("#confirm-warn")
    dash.fill("#confirm-reason", "a little more push-off")
    assert dash.is_disabled("#confirm-ok")
    dash.check("#confirm-checks input")
    dash.click("#confirm-ok")
    dash.wait_for_selector("#toast:has-text('runs')")
    dash.close()
    # the e-stop on the Sessions page, mid-trial
    page.click("#estop")
    page.wait_for_selector("#estop-banner:not([hidden])")
    page.wait_for_selector("#now-card .estop-note:has-text('E-stop latched during this trial')")
    page.wait_for_selector(f"#trial-body tr[data-trial='{trial_id}'] :text('E-stop during the trial')")
    assert "1 change of gains or mode" in page.inner_text(f"#trial-body tr[data-trial='{trial_id}']")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "sessions-mid-trial.png"), full_page=True)
    trial = page.request.get(f"{served.url}/api/trials/{trial_id}").json()["trial"]
    assert trial["marks"] == {"estop": True, "gain_changes": 1}
    # reset mid-trial: the card no longer says the knee is passive
    page.click("#estop-reset")
    page.click("#confirm-ok")
    page.wait_for_selector("#estop-banner", state="hidden")
    page.wait_for_selector("#now-card .estop-note:has-text('has been reset: the knee gives torque again')")
    assert "the knee is passive" not in page.inner_text("#now-card")
    # an early stop asks; walking again later leaves the step due
    page.click("#now-card button:has-text('Stop trial')")
    page.wait_for_selector("#confirm[open]")
    assert "Stop before the minimum time?" in page.inner_text("#confirm")
    page.click("#confirm-again")
    page.wait_for_selector(f"#trial-body tr[data-trial='{trial_id}'] :text('its step stays due')")
    assert "Condition 1, mode 1" in page.inner_text("#now-card")   # still the due step
    page.click(f"#trial-body tr[data-trial='{trial_id}'] button:has-text('Accept anyway')")
    page.wait_for_selector("#confirm[open]")
    page.fill("#confirm-reason", "enough walking before the stop")
    page.click("#confirm-ok")
    page.wait_for_selector(f"#trial-body tr[data-trial='{trial_id}'] :text('accepted by therapist')")
    page.wait_for_selector("#now-card :text('Condition 1, mode 2')")
    assert context.errors == [] and context.outside == []


def test_the_sessions_page_in_german(page, served):
    csrf = page.request.get(served.url + "/api/auth/me").json()["csrf_token"]
    assert page.request.put(served.url + "/api/auth/me/language", data={"language": "de"},
                            headers={"X-CSRF-Token": csrf}).status == 200
    try:
        page.reload()
        page.wait_for_selector("#estop:has-text('NOT-HALT')")
        page.wait_for_selector("#trial-head th:has-text('Versuch')")
        empty = page.evaluate("""() => [...document.querySelectorAll('[data-t]')]
            .filter((e) => !e.closest('[hidden]') && e.textContent.trim() === '').map((e) => e.dataset.t)""")
        assert empty == [], empty
        assert "1,80 m" in page.inner_text("#subject-facts")      # numbers in the German format
        # the shipped protocols carry their German titles and descriptions (a custom one without them: English)
        pagel = page.text_content("#protocol-select option[value=pagel2017]")
        assert pagel.startswith("Pagel et al. 2017, Pilotversuch"), pagel
        assert page.text_content("#protocol-select option[value=browser]").startswith("One condition")
        # the notes box and the archive job speak German too, and the report is built in German
        assert page.inner_text("#archive-build") == "De-identifiziertes Archiv erstellen"
        notes = page.inner_text("#notes-form")
        assert "Notizen zur Sitzung" in notes and "Notizen zur Person" in notes and "Notizen speichern" in notes
        page.fill("#notes-session", "Schaft neu angepasst.")
        page.click("#notes-form button[type=submit]")
        page.wait_for_selector("#toast:has-text('Notizen gespeichert.')")
        page.wait_for_selector("#notes-state:has-text('zuletzt bearbeitet von therapist')")
        page.click("#archive-build")
        page.wait_for_selector("#archive-links a:has-text('De-identifiziertes Archiv (zip)')", timeout=60000)
        took = page.inner_text("#archive-what")
        assert re.fullmatch(r"fertig in \d+(,\d)? s", took), took
        steps = page.evaluate("""async () => { const { jobStep } = await import("/messages.js");
            return ["queued", "reading the session", "analysing trial 3", "tables", "figure 2", "audit log",
                    "trial 4", "done", "something new"].map(jobStep); }""")
        assert steps == ["in der Warteschlange", "Sitzung wird gelesen", "Versuch 3 wird analysiert", "Tabellen",
                         "Abbildung 2", "Änderungsprotokoll", "Versuch 4", "fertig", "something new"]
        with page.expect_request("**/report?lang=*") as req:
            page.click("#report-build")
        assert req.value.url.endswith("lang=de")
        page.wait_for_selector("#report-links a:has-text('Bericht (PDF)')", timeout=120000)
        assert "Sitzungen von" in page.inner_text("#sessions-card")
        page.select_option("#language", "en")                      # the switch on this page
        page.wait_for_selector("#estop:has-text('E-STOP')")
        assert page.request.get(served.url + "/api/auth/me").json()["user"]["language"] == "en"
    finally:
        page.request.put(served.url + "/api/auth/me/language", data={"language": ""}, headers={"X-CSRF-Token": csrf})
