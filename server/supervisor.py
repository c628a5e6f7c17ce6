"""``kneetune serve``: start the controller and the server, watch them, shut them down cleanly.

Processes::

    kneetune serve (this supervisor, normal priority)
      |- controller process  python -m controller.runtime.process   1 kHz, real-time when permitted
      `- server process      python -m server.process       uvicorn + FastAPI (+ viser later)

The supervisor creates the shared-memory segment (telemetry ring, mailbox) and removes it at
the end; the children attach to it by name. Each child runs in its own session, so a Ctrl-C in
the terminal reaches only the supervisor, which then stops the server first and the
controller last (the controller puts the plant in a safe state when it stops). Each child also
asks the kernel for SIGTERM should the supervisor die, and the segment is known to the
multiprocessing resource tracker, so even a killed supervisor leaves nothing behind.

A server that dies is restarted: the controller keeps running with its current parameters.
A controller that dies is reported, marked DIED in the segment (the dashboard says so), and
not restarted: a patient must not find the knee restarted under them without being told.

``KNEETUNE_PLANT_FACTORY=module:callable`` (developers only) makes the controller drive the
plant that callable returns.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from types import FrameType

from controller.logs import configure, console, fields, logger
from controller.paths import default_data_dir
from controller.runtime.ipc import H, Lifecycle, Segment

from . import instances
from .disk import free_bytes

#: How long the controller may take to start (plant start-up, JIT warm-up), s.
CONTROLLER_START_S = 120.0
#: How long the server may take to answer its first request, s.
SERVER_START_S = 90.0
#: How long a child gets to stop after SIGTERM before it is killed, s.
STOP_GRACE_S = 5.0
POLL_S = 0.1
#: A running controller whose last tick is older than this is reported as stalled, s.
STALL_S = 1.0
#: A data disk with less free than this is named as why the dashboard did not start, bytes.
FULL_DISK_BYTES = 1_000_000


def _describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


log = logger("supervisor")


def _say(msg: str, level: int = logging.INFO, **event: object) -> None:
    """A console line of the supervisor (never raises: `controller.logs`); ``event`` fields make it greppable."""
    log.log(level, f"{msg}  {fields(**event)}" if event else msg)


def _tell(msg: str) -> None:
    """A line for the user on stdout (where to point the browser)."""
    console(f"kneetune: {msg}", sys.stdout)


class Supervisor:
    """Owns the segment and the two child processes of one ``kneetune serve``.

    Parameters
    ----------
    plant : {"sim", "hardware"}
    profile : str or None
        Hardware profile path.
    host, port, viser_port : str, int, int
        Where the dashboard (and the 3D view) listen.
    data_dir : Path
    viser_host : str or None
        Address of the 3D view (it has no login); None: the server's default, loopback.
    server_env : dict or None
        Further ``KNEETUNE_*`` settings of the server (proxy, host names, disk thresholds).
    sim_plant : {"patient", "replay"}
        What the simulator is: the virtual patient, or the replay walking simulator.
    subject : str
        The virtual patient's body (``S1``, ``S2``, ``A``).
    """

    def __init__(self, plant: str, profile: str | None, host: str, port: int, viser_port: int,
                 data_dir: Path, viser_host: str | None = None, server_env: dict[str, str] | None = None,
                 sim_plant: str = "patient", subject: str = "S1") -> None:
        self.plant = plant
        self.sim_plant = sim_plant
        self.subject = subject
        self.profile = profile
        self.host = host
        self.port = port
        self.viser_port = viser_port
        self.viser_host = viser_host
        self.data_dir = data_dir
        self.server_env = dict(server_env or {})
        self.seg: Segment | None = None
        self.controller: subprocess.Popen | None = None
        self.server: subprocess.Popen | None = None
        self.recorder: subprocess.Popen | None = None
        self.controller_died = False
        self._stop_signal: int | None = None
        self._server_started_at = 0.0
        self._server_restarts = 0
        self._stalled = False
        self._view_file = instances.runtime_dir() / f"serve-{os.getpid()}.view.json"
        self._registered: Path | None = None

    # -- children -------------------------------------------------------------------------------
    def plant_detail(self) -> str:
        """Which plant runs, for the sessions (`server.settings.Settings.plant_detail`)."""
        if self.plant != "sim":
            return "profile:" + re.sub(r"[^A-Za-z0-9_.-]", "_", Path(self.profile).stem)[:100] if self.profile else ""
        return f"patient:{self.subject}" if self.sim_plant == "patient" else self.sim_plant

    def _env(self) -> dict[str, str]:
        assert self.seg is not None
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env.update(KNEETUNE_SHM_NAME=self.seg.name, KNEETUNE_HOST=self.host,
                   KNEETUNE_PORT=str(self.port), KNEETUNE_VISER_PORT=str(self.viser_port),
                   KNEETUNE_DATA_DIR=str(self.data_dir), KNEETUNE_PLANT=self.plant,
                   KNEETUNE_VIEW_FILE=str(self._view_file), KNEETUNE_PLANT_DETAIL=self.plant_detail())
        if self.viser_host:
            env["KNEETUNE_VISER_HOST"] = self.viser_host
        env.update(self.server_env)
        return env

    def _spawn(self, argv: list[str]) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, *argv, "--parent-pid", str(os.getpid())],
                                env=self._env(), start_new_session=True, stdin=subprocess.DEVNULL)

    def controller_argv(self, shm_name: str) -> list[str]:
        """The controller process's arguments (after the interpreter) for segment ``shm_name``."""
        argv = ["-m", "controller.runtime.process", "--shm", shm_name, "--plant", self.plant]
        if self.profile:
            argv += ["--profile", self.profile]
        else:
            argv += ["--sim-plant", self.sim_plant, "--subject", self.subject]
        if os.environ.get("KNEETUNE_PLANT_FACTORY"):
            argv += ["--plant-factory", os.environ["KNEETUNE_PLANT_FACTORY"]]
        return argv

    def start_controller(self) -> None:
        """Start the controller process (`wait_controller_running` waits for its loop)."""
        what = ("hardware" if self.plant != "sim" else f"virtual patient {self.subject}"
                if self.sim_plant == "patient" else "replay walking simulator")
        _say(f"starting the controller ({what})", event="start", process="controller")
        assert self.seg is not None
        self.controller = self._spawn(self.controller_argv(self.seg.name))

    def wait_controller_running(self) -> bool:
        """Wait until the controller's loop runs; False (with a message) if it did not."""
        assert self.seg is not None and self.controller is not None
        deadline = time.monotonic() + CONTROLLER_START_S
        while time.monotonic() < deadline and self._stop_signal is None:
            state = self.seg.state()
            if state == Lifecycle.RUNNING:
                return True
            code = self.controller.poll()
            if code is not None or state == Lifecycle.FAILED:
                self.controller.wait()
                why = self.seg.error() or _describe_exit(self.controller.returncode)
                _say(f"the controller could not start: {why}", logging.ERROR, event="start_failed",
                     process="controller")
                return False
            time.sleep(POLL_S)
        if self._stop_signal is None:
            _say(f"the controller did not start within {CONTROLLER_START_S:g} s", logging.ERROR,
                 event="start_timeout", process="controller")
        return False

    def start_recorder(self) -> None:
        """Start (or restart) the recorder process (`sessions.recorder`): trials to disk, crash-safe."""
        assert self.seg is not None
        self.recorder = self._spawn(["-m", "sessions.recorder", "--shm", self.seg.name,
                                     "--data-dir", str(self.data_dir)])
        self._recorder_started_at = time.monotonic()

    def _check_recorder(self) -> None:
        code = self.recorder.poll() if self.recorder is not None else None
        if code is None or time.monotonic() - self._recorder_started_at < 1.0:   # at most one restart a second
            return
        _say(f"the recorder {_describe_exit(code)}; restarting it (it continues the running trial "
             "from the ring)", logging.WARNING, event="restart", process="recorder",
             exit_code=code)
        self.start_recorder()

    def start_server(self) -> None:
        """Start (or restart) the server process."""
        self.server = self._spawn(["-m", "server.process"])
        self._server_started_at = time.monotonic()

    def wait_server_ready(self) -> bool:
        """Wait until the server answers ``GET /api/status``; False if it exited first."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        url = f"http://{host}:{self.port}/api/status"
        assert self.server is not None
        deadline = time.monotonic() + SERVER_START_S
        while time.monotonic() < deadline and self._stop_signal is None:
            if self.server.poll() is not None:
                return False
            try:
                with urllib.request.urlopen(url, timeout=1.0) as resp:
                    if resp.status == 200:
                        return True
            except urllib.error.HTTPError as exc:
                if exc.code == 401:  # up; /api/status needs a login
                    return True
            except (urllib.error.URLError, OSError):
                pass
            time.sleep(POLL_S)
        return False

    # -- watching -------------------------------------------------------------------------------
    def _check_controller(self) -> None:
        assert self.seg is not None and self.controller is not None
        code = self.controller.poll()
        if code is None:
            self._check_heartbeat()
            return
        if self.controller_died:
            return
        self.controller_died = True
        reason = self.seg.error()
        if self.seg.state() != Lifecycle.FAILED:
            self.seg.set_state(Lifecycle.DIED, code)
        _say("\n".join(("=" * 72,
                         f"THE CONTROLLER STOPPED ({_describe_exit(code)}){': ' + reason if reason else ''}.",
                         "The knee is no longer controlled. It is not restarted automatically: make the patient",
                         "safe, read the messages above, then stop (Ctrl-C) and start `kneetune serve` again.",
                         "=" * 72)), logging.CRITICAL, event="stopped", process="controller", exit_code=code)

    def _check_heartbeat(self) -> None:
        # A live process whose loop does not tick (a plant call that hangs) is reported too.
        assert self.seg is not None
        beat = int(self.seg.header[H.HEARTBEAT_NS])
        if not beat or self.seg.state() != Lifecycle.RUNNING:
            return
        age_s = (time.perf_counter_ns() - beat) / 1e9
        if age_s > STALL_S and not self._stalled:
            self._stalled = True
            _say(f"the controller's loop has not ticked for {age_s:.1f} s (process alive)", logging.WARNING,
                 event="stall", process="controller", age_s=round(age_s, 1))
        elif age_s < STALL_S and self._stalled:
            self._stalled = False
            _say("the controller's loop ticks again", event="stall_end", process="controller")

    def _check_server(self) -> None:
        assert self.server is not None
        code = self.server.poll()
        if code is None:
            return
        uptime = time.monotonic() - self._server_started_at
        self._server_restarts = self._server_restarts + 1 if uptime < 10 else 1
        delay = min(10.0, 0.5 * 2 ** (self._server_restarts - 1))
        _say(f"the server process {_describe_exit(code)} after {uptime:.1f} s; the controller keeps "
             f"running; restarting the server in {delay:g} s", logging.WARNING, event="restart", process="server",
             exit_code=code)
        end = time.monotonic() + delay
        while time.monotonic() < end and self._stop_signal is None:
            time.sleep(POLL_S)
        if self._stop_signal is None:
            self.start_server()

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self._stop_signal = signum

    # -- shutting down --------------------------------------------------------------------------
    @staticmethod
    def _stop_child(proc: subprocess.Popen | None, what: str) -> None:
        if proc is None or proc.poll() is not None:
            return
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            _say(f"the {what} did not stop within {STOP_GRACE_S:g} s: killing it", logging.WARNING,
                 event="kill", process=what)
            proc.kill()
            proc.wait()

    def _view_url(self) -> str | None:
        """The 3D view's address as the server process wrote it (None without a view)."""
        try:
            doc = json.loads(self._view_file.read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or not doc.get("port"):
            return None
        host = doc.get("host") or "127.0.0.1"
        host = "127.0.0.1" if host in ("0.0.0.0", "", "::") else host
        return f"http://{f'[{host}]' if ':' in host else host}:{doc['port']}/"

    def _banner(self) -> None:
        """Where to point the browser (dashboard and 3D view) and where the data goes; announce this server."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        dashboard, view = f"http://{host}:{self.port}/", self._view_url()
        self._registered = instances.register(self.data_dir, dashboard, view)
        _tell(f"dashboard at {dashboard}  (Ctrl-C to stop)")
        _tell(f"3D view at {view}" if view else "no 3D view (see the messages above)")
        _tell(f"data directory {self.data_dir.resolve()} (add accounts with "
              f"`kneetune user add NAME --role ROLE --data-dir {self.data_dir.resolve()}`)")

    def shutdown(self) -> None:
        """Stop the server, then the controller, then remove the segment."""
        instances.unregister(self._registered)
        instances.unregister(self._view_file)
        self._stop_child(self.server, "server")
        self._stop_child(self.controller, "controller")
        self._stop_child(self.recorder, "recorder")  # last: it drains the ring's final records
        if self.seg is not None:
            self.seg.close()
            self.seg.unlink()
            self.seg = None

    def _why_no_dashboard(self) -> str:
        """The likely reason the server process did not come up: a full data disk, else the port."""
        free = free_bytes(self.data_dir)
        if 0 <= free < FULL_DISK_BYTES:
            return (f"the dashboard could not start: the data disk of {self.data_dir} is full ({free} bytes free; "
                    "the store cannot be opened). Free space on it and start again")
        return (f"the dashboard could not start on {self.host}:{self.port} (is the port in use? "
                "choose another with --port)")

    def run(self) -> int:
        """Run until Ctrl-C or SIGTERM; returns the exit status of ``kneetune serve``."""
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            self.data_dir.mkdir(parents=True, exist_ok=True)
            instances.make_runtime_dir()
            self.seg = Segment.create()
            self.start_controller()
            # the recorder and the server start while the controller warms up (about 1.4 s of a
            # 7 s start); they attach to the segment, which exists already
            self.start_recorder()
            self.start_server()
            if not self.wait_controller_running():
                return 0 if self._stop_signal is not None else 1
            if not self.wait_server_ready():
                if self._stop_signal is not None:
                    return 0
                _say(self._why_no_dashboard())
                return 1
            self._banner()
            while self._stop_signal is None:
                self._check_controller()
                self._check_server()
                self._check_recorder()
                time.sleep(POLL_S)
            _say(f"{signal.Signals(self._stop_signal).name}: shutting down")
            return 1 if self.controller_died else 0
        finally:
            self.shutdown()
            for s, h in old.items():
                signal.signal(s, h)


def main(args: argparse.Namespace) -> int:
    """Entry point of ``kneetune serve`` (arguments from `server.cli`)."""
    configure()
    plant = "hardware" if args.hardware else "sim"
    data_dir = Path(args.data_dir) if args.data_dir else default_data_dir()
    server_env: dict[str, str] = {}
    if args.forwarded_allow_ips:
        server_env["KNEETUNE_FORWARDED_ALLOW_IPS"] = args.forwarded_allow_ips
    if args.allowed_host:
        server_env["KNEETUNE_ALLOWED_HOSTS"] = json.dumps(args.allowed_host)
    if args.disk_warn_mb is not None:
        server_env["KNEETUNE_DISK_WARN_BELOW_BYTES"] = str(int(args.disk_warn_mb * 1e6))
    if args.trial_min_mb is not None:
        server_env["KNEETUNE_TRIAL_MIN_BYTES"] = str(int(args.trial_min_mb * 1e6))
    sup = Supervisor(plant, args.hardware, args.host, args.port, args.viser_port, data_dir,
                     args.viser_host, server_env, args.sim_plant, args.subject)
    return sup.run()
