"""Fuzzing every API route with schemathesis over the OpenAPI of a real ``kneetune serve``.

The server is the real one (uvicorn on a free loopback port, the controller on the simulator,
SQLite in a temporary data directory); schemathesis loads the schema the server publishes at
``/openapi.json`` and sends generated requests, valid and invalid, through an administrator's
session (cookie and CSRF header), so every route is reached past its access checks. Each
response must not be a 5xx and must match the schema the route documents for its status code.

Bounded: ``KNEETUNE_FUZZ_EXAMPLES`` examples per operation (default 12) and a time limit on the
test. Left out: ``POST /api/auth/logout`` (it would end the fuzzing session); login and setup
are fuzzed anonymously in their own test (no session needed, and the login rate limit then
answers 429, which is a correct answer).

The serial parsers are fuzzed with hypothesis where they are defined: random and mutated byte
streams into the knee-board decoder in ``tests/controller/hw/test_kneeboard.py`` (never raises, never
yields a frame with a bad CRC) and into the Yost 3-Space stream parser in
``tests/controller/hw/test_yost.py``.
"""

from __future__ import annotations

import os

import pytest
import requests
import schemathesis
from hypothesis import HealthCheck, Phase, settings
from schemathesis.checks import content_type_conformance, not_a_server_error, response_schema_conformance

from server.routes.reports import WAIT_ARCHIVE_S
from tests.support.serve import PASSWORD

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

EXAMPLES = int(os.environ.get("KNEETUNE_FUZZ_EXAMPLES", "12"))
CHECKS = [not_a_server_error, response_schema_conformance, content_type_conformance]


@pytest.fixture(scope="module")
def api_schema(served):
    return schemathesis.openapi.from_url(served.url + "/openapi.json")


@pytest.fixture(scope="module")
def admin(served):
    """A requests session logged in as admin, sending the CSRF header on every request."""
    s = requests.Session()
    r = s.post(served.url + "/api/auth/login", json={"username": "admin", "password": PASSWORD}, timeout=10)
    r.raise_for_status()
    s.headers["X-CSRF-Token"] = r.json()["csrf_token"]
    yield s
    s.close()


schema = schemathesis.pytest.from_fixture("api_schema")
_fuzz = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                 phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))


@schema.exclude(path="/api/auth/logout").exclude(path_regex="^/api/auth/(login|setup)$").parametrize()
@_fuzz
def test_every_route_with_a_session(case, admin, served):
    # the archive is built while the request waits (up to server.routes.reports.WAIT_ARCHIVE_S)
    case.call_and_validate(base_url=served.url, session=admin, checks=CHECKS, timeout=WAIT_ARCHIVE_S + 30)


@schema.include(path_regex="^/api/auth/(login|setup)$").parametrize()
@_fuzz
def test_login_and_setup_anonymously(case, served):
    with requests.Session() as anonymous:
        case.call_and_validate(base_url=served.url, session=anonymous, checks=CHECKS)


def test_the_session_survived_the_fuzzing(admin, served):
    # the fuzzer must really have been logged in all along (else every call was a cheap 401)
    r = admin.get(served.url + "/api/auth/me", timeout=10)
    assert r.status_code == 200 and r.json()["user"]["role"] == "admin"
    assert "Traceback" not in served.log(), served.log()[-3000:]
