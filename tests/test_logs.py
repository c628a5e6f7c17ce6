"""The logging of every process: a line it cannot write is dropped, never raised; the log file rotates."""

from __future__ import annotations

import contextlib
import logging
import os

import pytest

from controller import logs


@pytest.fixture(autouse=True)
def _restore():
    yield
    logs.configure()   # the console of every test (tests/conftest.py)


def test_a_full_disk_or_a_closed_pipe_loses_the_line_not_the_process(tmp_path, capsys):
    """Nothing raises, and no "--- Logging error ---" traceback goes to stderr (logging's own handler writes one
    per lost line, to a console that may be the very file on the full disk)."""
    full = open("/dev/full", "w")  # noqa: SIM115 (every write is ENOSPC)
    logs.configure(stream=full)
    logs.logger("supervisor").warning("the recorder exited; restarting it")
    logs.configure(stream=open(os.devnull, "w"))  # noqa: SIM115
    with contextlib.suppress(OSError):             # the buffer still holds the line the disk refused
        full.close()
    r, w = os.pipe()
    os.close(r)                                            # nobody reads: EPIPE
    pipe = os.fdopen(w, "w")
    logs.configure(stream=pipe)
    logs.logger("recorder").error("trial 3: cannot write")
    logs.configure(stream=open(os.devnull, "w"))  # noqa: SIM115
    with contextlib.suppress(OSError):
        pipe.close()
    closed = open(tmp_path / "x.log", "w")  # noqa: SIM115
    closed.close()                                         # ValueError: I/O on a closed file
    logs.configure(stream=closed)
    logs.logger("server").info("still here")
    assert "Logging error" not in capsys.readouterr().err


def test_lines_carry_their_logger_and_greppable_fields(tmp_path, capsys):
    logs.configure(log_dir=tmp_path)
    log = logs.logger("supervisor")
    log.warning("restarting %s", "the recorder")
    log.warning(logs.fields(event="restart", process="recorder", exit_code=-9, why="killed by a signal"))
    text = (tmp_path / logs.LOG_NAME).read_text()
    assert "WARNING kneetune.supervisor: restarting the recorder" in text
    assert 'event=restart process=recorder exit_code=-9 why="killed by a signal"' in text
    assert "kneetune.supervisor" in capsys.readouterr().err


def test_the_log_file_rotates_and_keeps_its_backups(tmp_path, monkeypatch):
    monkeypatch.setattr(logs, "LOG_BYTES", 2000)
    logs.configure(log_dir=tmp_path, stream=open(os.devnull, "w"))  # noqa: SIM115
    log = logs.logger("server")
    for i in range(400):
        log.info("line %d %s", i, "x" * 40)
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == [logs.LOG_NAME, *(f"{logs.LOG_NAME}.{k}" for k in range(1, logs.LOG_BACKUPS + 1))], files
    assert all(p.stat().st_size <= 2100 for p in tmp_path.iterdir())
    assert "line 399" in (tmp_path / logs.LOG_NAME).read_text()


def test_a_log_directory_that_cannot_be_made_leaves_the_console(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    logs.configure(log_dir=tmp_path / "file" / "logs")     # a path through a file
    logs.logger("server").info("on the console")
    err = capsys.readouterr().err
    assert "no log file in" in err and "on the console" in err
    assert [type(h) for h in logging.getLogger(logs.ROOT).handlers] == [logs.ConsoleHandler]
