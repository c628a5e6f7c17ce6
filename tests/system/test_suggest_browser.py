"""Suggested gains in a real headless Chromium against a real `kneetune serve` (simulator): the therapist
clicks "Suggest gains", starts a tiny search, sees its progress and the result (predicted metrics of the
running schedule and the proposal, the diff), loads it into the gains table, and applies it through the
table's confirmation with the reason pre-filled; the change log shows it, and the job changed nothing
before that click.

The server's defaults for dashboard jobs are made tiny (``KNEETUNE_TUNING_*``) so the search takes seconds.
Needs Debian's ``chromium`` and the ``playwright`` package, as the other browser tests.
"""

from __future__ import annotations

import os
import re

import httpx
import pytest

from tests.support.browser import ARGS, ARTIFACTS, CHROMIUM, require_browser
from tests.support.serve import PASSWORD, login, serving

playwright_api = require_browser()

pytestmark = pytest.mark.slow

TINY_ENV = {"KNEETUNE_TUNING_SECONDS": "3", "KNEETUNE_TUNING_SEEDS": "1", "KNEETUNE_TUNING_HELDOUT_SEEDS": "1",
            "KNEETUNE_TUNING_HELDOUT_SECONDS": "3", "KNEETUNE_TUNING_WORKERS": "1"}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    saved = {k: os.environ.get(k) for k in TINY_ENV}
    os.environ.update(TINY_ENV)
    try:
        with serving(tmp_path_factory.mktemp("serve")) as s:
            yield s
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture(scope="module")
def session_id(served):
    with httpx.Client(base_url=served.url) as c:
        login(c, "therapist")
        subj = c.post("/api/subjects", json={"code": "G01", "height_m": 1.75, "mass_kg": 78.0,
                                             "prosthetic_side": "right", "amputation_level": "transfemoral"})
        assert subj.status_code == 201, subj.text
        sess = c.post("/api/sessions", json={"subject_id": subj.json()["id"], "protocol_id": "pagel2017-short"})
        assert sess.status_code == 201, sess.text
        # ViscImp's late swing damped so hard the knee hardly extends (NeurImp runs, so the patient walks on):
        # a ViscImp search from there finds a better schedule on any machine, not only within the walks' noise
        v = c.get("/api/gains").json()["version"]
        r = c.put("/api/gains", headers={"If-Match": f'"{v}"'},
                  json={"schedule": {"state4": {"B": 0.6}}, "reason": "a swing for the search to improve"})
        assert r.status_code == 200, r.text
        return sess.json()["id"]


def test_suggest_review_and_apply(served, session_id):
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        ctx = browser.new_context(viewport={"width": 1440, "height": 1000})
        ctx.route(f"http://127.0.0.1:{served.viser_port}/**", lambda route: route.abort())  # spare the CPU
        page = ctx.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(served.url + f"/#suggest={session_id}")
        page.fill("#login-form [name=username]", "therapist")
        page.fill("#login-form [name=password]", PASSWORD)
        page.click("#login-form button[type=submit]")
        page.wait_for_selector("#dash:not([hidden])")
        page.wait_for_function("() => document.querySelector('#suggest-for').textContent.includes('G01')")
        version = page.request.get(served.url + "/api/gains").json()["version"]

        page.click("#suggest-open")
        assert page.input_value("#suggest-mode") == "neurimp"          # the running mode
        assert "At least 37 for this mode" in page.inner_text("#suggest-minimum")
        page.select_option("#suggest-mode", "viscimp")
        assert "At least 31 for this mode" in page.inner_text("#suggest-minimum")
        page.fill("#suggest-evaluations", "13")          # too few to move the search: the form refuses it
        page.click("#suggest-form button[type=submit]")
        assert page.evaluate("() => !document.querySelector('#suggest-evaluations').validity.valid")
        assert page.request.get(served.url + "/api/tuning/jobs").json() == []
        page.fill("#suggest-evaluations", "31")
        page.click("#suggest-form button[type=submit]")
        page.wait_for_selector("#suggest-progress:not([hidden])", timeout=10000)
        assert re.search(r"Job \d+", page.inner_text("#suggest-what"))
        # before the first batch is scored the bar is indeterminate, not an empty bar
        assert page.evaluate("""() => { const b = document.querySelector('#suggest-bar');
            return !b.hasAttribute('value') || b.value > 0; }""")
        page.wait_for_selector("#suggest-result:not([hidden])", timeout=240000)
        assert "not a prescription" in page.inner_text("#suggest-result")
        metrics = page.inner_text("#suggest-metrics")
        for label in ("stance RMSE", "full gait cycles", "falls", "hip effort"):
            assert label in metrics
        assert f"at the job's start (version {version})" in page.inner_text("#suggest-metrics-head")
        diff = page.locator("#suggest-diff li").all_inner_texts()
        assert diff and all("→" in d for d in diff)
        result = page.request.get(served.url + "/api/tuning/jobs").json()[0]
        result = page.request.get(served.url + f"/api/tuning/jobs/{result['id']}").json()["result"]
        ranked = [c for c in result["changes"] if c["in_proposal"]]
        assert len(diff) == len(ranked)                  # the one worth most first, each with its effect
        for text, c in zip(diff, ranked, strict=True):
            assert text.startswith(c["state"][-1] + " ·") and "without it the tuning cost rises by" in text
        left = [c for c in result["changes"] if not c["in_proposal"]]
        assert ("Left out" in page.inner_text("#suggest-note")) == bool(left)
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.locator("#suggest").screenshot(path=str(ARTIFACTS / "suggest-gains.png"))
        # the job applied nothing
        assert page.request.get(served.url + "/api/gains").json()["version"] == version

        page.click("#suggest-apply")
        assert page.locator(".gains td.changed").count() == len(diff)
        page.click("#btn-review")
        page.wait_for_selector("#confirm[open]")
        job = page.request.get(served.url + "/api/tuning/jobs").json()[0]["id"]
        assert page.input_value("#confirm-reason") == f"suggested by tuning job {job}"
        assert page.locator("#confirm-list li").count() == len(diff)
        for box in page.locator(".confirm-check").all():   # large changes, if any, each ticked
            box.check()
        page.click("#confirm-ok")
        page.wait_for_function(f"() => document.querySelector('#gains-version').textContent.includes('{version + 1}')",
                               timeout=10000)
        page.wait_for_function("() => document.querySelector('#audit-body').textContent"
                               f".includes('suggested by tuning job {job}')", timeout=10000)
        assert page.locator(".gains td.changed").count() == 0
        page.wait_for_function("() => document.querySelector('#suggest-note').textContent"
                               f".includes('as version {version + 1}')", timeout=10000)
        assert "no change" not in page.inner_text("#suggest-note")   # applied, not "nothing found"
        # a viewer sees the job and its result, and can neither start, cancel nor apply
        vctx = browser.new_context()
        vctx.route(f"http://127.0.0.1:{served.viser_port}/**", lambda route: route.abort())  # spare the CPU
        viewer = vctx.new_page()
        viewer.goto(served.url + f"/#suggest={session_id}")
        viewer.fill("#login-form [name=username]", "viewer")
        viewer.fill("#login-form [name=password]", PASSWORD)
        viewer.click("#login-form button[type=submit]")
        viewer.wait_for_selector("#suggest-result:not([hidden])", timeout=60000)
        assert viewer.is_disabled("#suggest-open") and viewer.is_disabled("#suggest-apply")
        assert errors == []
        browser.close()
