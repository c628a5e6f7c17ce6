"""The Sessions page's notes box and de-identified archive job, in a real headless Chromium against a real
`kneetune serve` (skipped with the reason without Chromium or playwright, as the other browser tests)."""

from __future__ import annotations

import io
import zipfile

import pytest

from sessions.clinic import Clinic
from sessions.simulate import simulated_session
from sessions.store import open_store
from tests.support.browser import ARGS, CHROMIUM, require_browser
from tests.support.serve import PASSWORD, Served

playwright_api = require_browser()

pytestmark = pytest.mark.slow


def test_notes_are_saved_refused_when_unsafe_and_the_archive_builds_with_progress(tmp_path):
    served = Served(tmp_path)
    clinic = Clinic(open_store(tmp_path))
    sid = simulated_session(clinic, tmp_path, seconds=3.0, user="therapist")
    subject_id = clinic.session(sid).subject_id
    try:
        served.wait_ready()
        with playwright_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_context(viewport={"width": 1280, "height": 900}).new_page()
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(served.url + "/")
            page.fill("#login-form [name=username]", "therapist")
            page.fill("#login-form [name=password]", PASSWORD)
            page.click("#login-form button[type=submit]")
            page.wait_for_selector("#dash:not([hidden])")
            page.goto(f"{served.url}/sessions.html#session={sid}")
            page.wait_for_selector(f"#notes-form[data-session='{sid}']")
            page.fill("#notes-session", "Socket refitted.\nWants more swing flexion.")
            page.fill("#notes-subject", "Uses a cane outdoors.")
            page.click("#notes-form button[type=submit]")
            page.wait_for_selector("#notes-state:has-text('last edited by therapist')")
            assert clinic.session(sid).notes == "Socket refitted.\nWants more swing flexion."
            assert clinic.subject(subject_id).notes == "Uses a cane outdoors."
            page.reload()
            page.wait_for_selector(f"#notes-form[data-session='{sid}']")
            assert page.input_value("#notes-session") == "Socket refitted.\nWants more swing flexion."
            page.fill("#notes-session", "dose \u202e01\u202c mg")
            page.click("#notes-form button[type=submit]")
            page.wait_for_selector("#notes-form .form-error:not([hidden])")
            assert "U+202E" in page.inner_text("#notes-form .form-error")
            assert clinic.session(sid).notes == "Socket refitted.\nWants more swing flexion."   # unchanged
            page.click("#archive-build")
            page.wait_for_selector("#archive-links a:has-text('De-identified archive')", timeout=60000)
            assert page.inner_text("#archive-what").startswith("done in")
            href = page.get_attribute("#archive-links a", "href")
            z = zipfile.ZipFile(io.BytesIO(page.request.get(served.url + href).body()))
            assert "session.json" in z.namelist() and b"Socket" not in b"".join(z.read(n) for n in z.namelist())
            browser.close()
        assert errors == []
    finally:
        served.stop()
