"""``kneetune tune`` as a user runs it: a real subprocess, its storage in the data directory."""

import json
import subprocess
import sys

TINY = ["--subject", "S1", "--mode", "viscimp", "--evaluations", "5", "--seeds", "1", "--heldout-seeds", "1",
        "--seconds", "3", "--heldout-seconds", "3", "--workers", "1"]


def _tune(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "server.cli", "tune", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def test_tune_prints_json_writes_the_put_body_and_stores_the_study(tmp_path):
    out = tmp_path / "proposal.json"
    p = _tune(*TINY, "--json", "--data-dir", str(tmp_path), "--study", "cli", "--out", str(out))
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert r["study"]["name"] == "cli" and r["study"]["evaluations_done"] == 5
    assert (tmp_path / "tuning.db").stat().st_size > 0
    assert r["study"]["storage"].endswith("tuning.db")
    assert json.loads(out.read_text()) == r["put_body"]
    # the stored study resumes: five more evaluations, the first five unchanged
    p2 = _tune(*[a if a != "5" else "10" for a in TINY], "--json", "--data-dir", str(tmp_path), "--study", "cli")
    assert p2.returncode == 0, p2.stderr
    r2 = json.loads(p2.stdout)
    assert r2["study"]["evaluations_done"] == 10 and r2["history"][:5] == r["history"]


def test_tune_prints_a_readable_table():
    p = _tune(*TINY, "--no-storage")
    assert p.returncode == 0, p.stderr
    assert "predicted on held-out seeds 1000" in p.stdout and "stance RMSE, deg" in p.stdout
    assert "not a prescription" in p.stdout


def test_bad_arguments_say_what_to_fix_and_run_nothing(tmp_path):
    p = _tune("--height", "1.8", "--no-storage")
    assert p.returncode == 2 and "--mass" in p.stderr
    bad = tmp_path / "start.json"
    bad.write_text('{"state2": {"k_i": 12}}')
    p = _tune("--start", str(bad), "--no-storage")
    assert p.returncode == 2 and "state2.k_i" in p.stderr
    p = _tune("--evaluations", "1", "--no-storage")
    assert p.returncode == 2 and "evaluations" in p.stderr
