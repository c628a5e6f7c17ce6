"""The same study on a local Ray head: the walks run as Ray tasks, the trials come out identical."""

import contextlib
import os
import secrets
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from controller.tune import TuneOptions, run_study
from tests.support.procs import session_members
from tests.support.serve import free_port

pytestmark = pytest.mark.slow

TINY = dict(subject="A", mode="neurimp", evaluations=6, seeds=1, heldout_seeds=1, seconds=3.0,
            heldout_seconds=3.0, popsize=5)


@pytest.fixture(scope="module")
def ray_head():
    ray_cli = shutil.which("ray")
    assert ray_cli, "the ray command is missing although the package imports"
    # a short path: Ray's unix sockets live below the temp dir (108-byte limit)
    tmp = Path(tempfile.mkdtemp(prefix="kt-ray-", dir="/tmp"))
    token = tmp / "token"
    token.write_text(secrets.token_hex(32))  # Ray 2.61 refuses to start a head without a token
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token)}
    port = free_port()
    head = subprocess.Popen([ray_cli, "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
                             "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={tmp / 'r'}"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 90
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            if head.poll() is not None or time.monotonic() > deadline:
                head.kill()
                pytest.fail(f"the Ray head did not start: {head.stderr.read().decode()[-2000:]}")
            time.sleep(0.5)
    old = os.environ.get("RAY_AUTH_TOKEN_PATH")
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    try:
        yield f"127.0.0.1:{port}"
    finally:
        if old is None:
            os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
        else:
            os.environ["RAY_AUTH_TOKEN_PATH"] = old
        # Ray's own SIGTERM shutdown takes ~30 s; a throwaway head is killed with all it started
        # (its workers have process groups of their own, but stay in the head's session)
        for pid in session_members(head.pid):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        head.wait(timeout=30)
        deadline = time.monotonic() + 10
        while (left := session_members(head.pid)) and time.monotonic() < deadline:
            time.sleep(0.1)
        shutil.rmtree(tmp, ignore_errors=True)
        assert not left, f"Ray processes outlived their head: {left}"


def test_a_study_on_a_ray_cluster_equals_the_local_run(ray_head):
    on_ray = run_study(TuneOptions(**TINY, ray_address=ray_head))
    local = run_study(TuneOptions(**TINY, workers=1))
    assert on_ray["study"]["engine"] == "ray" and on_ray["study"]["workers"] == 2
    assert [h["cost"] for h in on_ray["history"]] == [h["cost"] for h in local["history"]]
    assert on_ray["proposal"] == local["proposal"] and on_ray["predicted"] == local["predicted"]
