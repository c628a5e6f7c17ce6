"""``kneetune bench soak``: a whole ``kneetune serve`` under a simulated clinic session, for minutes or hours.

What runs: a real ``kneetune serve`` (supervisor, controller on the virtual patient, uvicorn
server with the 3D view, and the recorder once the supervisor starts one) on free loopback
ports with a throw-away data directory and one therapist account. Attached to it:

* ``--clients N`` browsers' worth of telemetry websockets (``/api/stream``), each counting its
  messages, the batches the server dropped for it, the ring records the server's hub lost and
  the gaps in the batch counter;
* a therapist who, every ``tune_every_s``, reads the gains and applies a change of state 1's
  stiffness (If-Match, audited), reads the status and the audit log;
* a trial started through the controller's mailbox at the start and stopped at the end, so the
  recorder (when there is one) writes every 1 kHz record of the run, which is then read back;
* this process's own ring reader, which keeps the controller's period of every tick.

Reported (JSON with ``--json``): memory of each process (VmRSS and its anonymous part, growth
from the end of the warm-up to the end, and the least-squares slope scaled to 30 min), the loop's
period error per window (p50/p99/p99.9/max, overruns, late > 1 ms), telemetry counts, the
recording, and ``"errors"``: how many unexpected things happened, with one line each in
``"error_details"`` (a refused request, a closed socket, a process that died or was replaced,
a traceback in the log, a recording with a gap). It asserts nothing: the test suite runs a
short version and checks the report; targets are in docs/safety.md.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import glob
import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import httpx

ROOT = Path(__file__).resolve().parents[1]
USER = "soak-therapist"
#: Trial id the soak records under (high, so it never meets a clinical trial's id).
TRIAL_ID = 990_001
#: Processes whose memory is followed, by the module they run.
MODULES = {"controller": "controller.runtime.process", "server": "server.process", "recorder": "sessions.recorder"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stat(pid: int) -> list[str] | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rindex(")") + 2:].split()


def children(pid: int) -> dict[str, int]:
    """The supervisor's children by role (`MODULES`), from /proc."""
    out = {}
    for d in glob.glob("/proc/[0-9]*"):
        st = _stat(int(d[6:]))
        if st is None or st[0] == "Z" or int(st[1]) != pid:
            continue
        try:
            cmd = Path(d, "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        for role, module in MODULES.items():
            if f"-m {module}" in cmd:
                out[role] = int(d[6:])
    return out


def memory_kb(pid: int) -> dict | None:
    """VmRSS and RssAnon of a process, kB (None if it is gone)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    vals = {}
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "RssAnon", "RssShmem"):
            vals[key] = int(rest.split()[0])
    return vals


class Report:
    """What the soak collects while it runs."""

    def __init__(self) -> None:
        self.errors: list[str] = []
        self.memory: dict[str, list[tuple[float, int, int]]] = {}
        self.pids: dict[str, int] = {}
        self.windows: list[dict] = []
        self.clients: list[dict] = []
        self.requests = 0
        self.gain_changes = 0
        self.ring_lost = 0

    def error(self, text: str) -> None:
        """Count one unexpected event (the first 200 are kept verbatim)."""
        if len(self.errors) < 200:
            self.errors.append(f"{time.strftime('%H:%M:%S')} {text}")
        else:
            self.errors[-1] = f"... and more ({text})"


def _window(t_s: float, periods_ns: np.ndarray, overruns: int, late_1ms: int) -> dict:
    err = np.abs(periods_ns - 1_000_000) / 1e3 if periods_ns.size else np.zeros(1)
    return {"t_end_s": round(t_s, 1), "ticks": int(periods_ns.size),
            "period_err_us": {"p50": round(float(np.percentile(err, 50)), 2),
                              "p99": round(float(np.percentile(err, 99)), 2),
                              "p999": round(float(np.percentile(err, 99.9)), 2),
                              "max": round(float(err.max()), 2)},
            "overruns": overruns, "late_gt_1ms": late_1ms}


class Soak:
    """One soak run (see the module docstring)."""

    def __init__(self, minutes: float, clients: int, data_dir: Path, *, window_s: float | None = None,
                 sample_s: float | None = None, tune_every_s: float = 30.0):
        self.duration_s = max(1.0, minutes * 60.0)
        self.n_clients = clients
        self.data_dir = data_dir
        self.window_s = window_s or (60.0 if self.duration_s >= 180 else max(2.0, self.duration_s / 4))
        self.sample_s = sample_s or min(30.0, max(1.0, self.duration_s / 20))
        self.tune_every_s = min(tune_every_s, max(2.0, self.duration_s / 4))
        self.password = secrets.token_urlsafe(18)
        self.port = _free_port()
        self.rep = Report()
        self.proc: subprocess.Popen | None = None
        self.log_path = data_dir / "serve.log"
        self._stop = False

    # -- the served system ------------------------------------------------------------------
    def start(self) -> None:
        from server.accounts import Accounts
        from server.auth import hash_password
        from sessions.store import open_store

        store = open_store(self.data_dir)
        accounts = Accounts(store)
        if accounts.user_with_hash(USER) is None:
            accounts.add_user(USER, "therapist", hash_password(self.password))
        store.close()
        env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "server.cli", "serve", "--port", str(self.port), "--viser-port",
                 str(_free_port()), "--data-dir", str(self.data_dir)],
                cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"kneetune serve exited ({self.proc.returncode}):\n{self.log()}")
            if "dashboard at" in self.log():
                break
            time.sleep(0.2)
        else:
            raise RuntimeError(f"kneetune serve did not start:\n{self.log()}")
        self.rep.pids = children(self.proc.pid)
        self.rep.pids["supervisor"] = self.proc.pid
        names = glob.glob(f"/dev/shm/kneetune-{self.proc.pid}-*")
        if len(names) != 1:
            raise RuntimeError(f"expected one segment of pid {self.proc.pid}, found {names}")
        self.shm = os.path.basename(names[0])

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def stop(self) -> int | None:
        """Ctrl-C the supervisor; its exit code (None if it had to be killed)."""
        if self.proc is None or self.proc.poll() is not None:
            return self.proc.returncode if self.proc else None
        self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            return None

    # -- the attached load ------------------------------------------------------------------
    async def _client(self, idx: int, cookie: str, end_t: float) -> None:
        from websockets.asyncio.client import connect

        c = {"client": idx, "messages": 0, "samples": 0, "dropped": 0, "lost": 0, "seq_gaps": 0,
             "reconnects": 0}
        self.rep.clients.append(c)
        url = f"ws://127.0.0.1:{self.port}/api/stream"
        while time.monotonic() < end_t and not self._stop:
            try:
                async with connect(url, additional_headers={"Cookie": cookie}, open_timeout=10,
                                   max_size=2**22) as ws:
                    last_seq = None
                    dropped_base = c["dropped"]
                    while time.monotonic() < end_t and not self._stop:
                        msg = json.loads(await asyncio.wait_for(ws.recv(), timeout=5))
                        c["messages"] += 1
                        c["samples"] += len(msg.get("t_s", ()))
                        c["lost"] += int(msg.get("lost", 0))
                        c["dropped"] = dropped_base + int(msg.get("dropped", 0))
                        seq = int(msg["seq"])
                        if last_seq is not None and seq != last_seq + 1:
                            c["seq_gaps"] += 1
                        last_seq = seq
            except Exception as exc:  # a closed or silent socket is an error of the run
                if time.monotonic() < end_t and not self._stop:
                    self.rep.error(f"websocket client {idx}: {type(exc).__name__}: {exc}")
                    c["reconnects"] += 1
                    await asyncio.sleep(1.0)

    async def _therapist(self, http: httpx.AsyncClient, end_t: float) -> None:
        k_values = (2.9, 3.1)
        n = 0
        while time.monotonic() < end_t and not self._stop:
            await asyncio.sleep(min(self.tune_every_s, max(0.0, end_t - time.monotonic())))
            if time.monotonic() >= end_t:
                break
            try:
                g = await http.get("/api/gains")
                self.rep.requests += 1
                if g.status_code != 200:
                    self.rep.error(f"GET /api/gains: {g.status_code} {g.text[:200]}")
                    continue
                v = g.json()["version"]
                r = await http.put("/api/gains", headers={"If-Match": str(v)},
                                   json={"schedule": {"state1": {"K": k_values[n % 2]}}, "reason": "soak"})
                self.rep.requests += 1
                n += 1
                if r.status_code != 200:
                    self.rep.error(f"PUT /api/gains: {r.status_code} {r.text[:200]}")
                else:
                    self.rep.gain_changes += 1
                for path in ("/api/status", "/api/audit?limit=20", "/api/mode"):
                    r = await http.get(path)
                    self.rep.requests += 1
                    if r.status_code != 200:
                        self.rep.error(f"GET {path}: {r.status_code} {r.text[:200]}")
                    elif path == "/api/status" and not r.json()["controller"]["running"]:
                        self.rep.error(f"the controller is not running: {r.text[:300]}")
            except Exception as exc:
                self.rep.error(f"therapist: {type(exc).__name__}: {exc}")

    def _check_children(self, current: dict[str, int]) -> None:
        """Report a process of ``kneetune serve`` that is gone or was replaced; note one that started late."""
        for role, pid in self.rep.pids.items():
            if role == "supervisor":
                continue
            if current.get(role) != pid:
                self.rep.error(f"the {role} process {pid} is gone (now: {current.get(role)})")
                self.rep.pids[role] = current.get(role, -1)
        for role, pid in current.items():
            if role not in self.rep.pids:
                self.rep.pids[role] = pid   # e.g. a recorder that started late

    async def _sampler(self, t0: float, end_t: float) -> None:
        assert self.proc is not None
        while not self._stop:
            now = time.monotonic()
            self._check_children(children(self.proc.pid))
            if self.proc.poll() is not None:
                self.rep.error(f"kneetune serve exited with {self.proc.returncode}")
                self._stop = True
                return
            for role, pid in self.rep.pids.items():
                m = memory_kb(pid) if pid > 0 else None
                if m:
                    self.rep.memory.setdefault(role, []).append(
                        (round(now - t0, 2), m.get("VmRSS", 0), m.get("RssAnon", 0)))
            if now >= end_t:
                return
            await asyncio.sleep(min(self.sample_s, max(0.05, end_t - now)))

    async def _ring(self, t0: float, end_t: float) -> None:
        from controller.runtime.ipc import RingReader, Segment

        seg = Segment.attach(self.shm)
        try:
            reader = RingReader(seg, "latest")
            chunks: list[np.ndarray] = []
            w_end = t0 + self.window_s
            c0 = reader.counters()
            while True:
                await asyncio.sleep(0.5)
                b = reader.read_new()
                self.rep.ring_lost += b.lost
                if b.records.size:
                    chunks.append(b.records["period_ns"].copy())
                now = time.monotonic()
                if now >= w_end or now >= end_t or self._stop:
                    c1 = reader.counters()
                    per = np.concatenate(chunks) if chunks else np.empty(0, np.int64)
                    self.rep.windows.append(_window(now - t0, per, c1["overruns"] - c0["overruns"],
                                                    c1["late_gt_1ms"] - c0["late_gt_1ms"]))
                    chunks, c0 = [], c1
                    w_end += self.window_s
                if now >= end_t or self._stop:
                    return
        finally:
            del reader
            seg.close()

    def _mailbox(self, command: dict) -> None:
        from controller.runtime.ipc import MailboxClient, Segment

        seg = Segment.attach(self.shm)
        try:
            mb = MailboxClient(seg)
            try:
                reply = mb.send(command, 5.0)
            finally:
                mb.close()
            if not reply.accepted:
                self.rep.error(f"mailbox {command['op']} refused: {reply.reason}")
        finally:
            seg.close()

    async def run_load(self) -> float:
        import httpx

        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{self.port}", timeout=10) as http:
            r = await http.post("/api/auth/login", json={"username": USER, "password": self.password})
            r.raise_for_status()
            http.headers["X-CSRF-Token"] = r.json()["csrf_token"]
            cookie = "; ".join(f"{k}={v}" for k, v in http.cookies.items())
            for _ in range(300):
                st = (await http.get("/api/status")).json()["controller"]
                if st["running"] and st.get("state"):
                    break
                await asyncio.sleep(0.2)
            await asyncio.to_thread(self._mailbox, {"op": "trial_start", "trial_id": TRIAL_ID, "label": "soak"})
            t0 = time.monotonic()
            end_t = t0 + self.duration_s
            tasks = [asyncio.create_task(self._client(i, cookie, end_t)) for i in range(self.n_clients)]
            tasks += [asyncio.create_task(self._therapist(http, end_t)),
                      asyncio.create_task(self._sampler(t0, end_t)),
                      asyncio.create_task(self._ring(t0, end_t))]
            await asyncio.gather(*tasks)
            assert self.proc is not None
            elapsed = time.monotonic() - t0
            if self.proc.poll() is None:
                await asyncio.to_thread(self._mailbox, {"op": "trial_stop", "trial_id": TRIAL_ID})
            return elapsed

    # -- the report -------------------------------------------------------------------------
    def _recording(self) -> dict | None:
        from sessions.recording import read_recording, recording_path

        path = recording_path(self.data_dir, TRIAL_ID)
        if "recorder" not in self.rep.pids:
            return None
        deadline = time.monotonic() + 10
        rec = None
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError, ValueError):
                rec = read_recording(path)
                if rec.complete:
                    break
            time.sleep(0.2)
        if rec is None:
            self.rep.error(f"no recording of the soak trial at {path}")
            return None
        ticks = rec.records["tick"]
        gaps = int(np.count_nonzero(np.diff(ticks) != 1)) if ticks.size > 1 else 0
        # a gap in the tick index is a missed deadline of the loop (counted as an overrun), not a loss
        missing = int((ticks[-1] - ticks[0] + 1) - ticks.size) if ticks.size else 0
        if not rec.complete:
            self.rep.error("the soak trial's recording has no end marker")
        if rec.lost_total or rec.torn_tail_bytes:
            self.rep.error(f"recording: {rec.lost_total} records lost, {rec.torn_tail_bytes} torn bytes")
        ovr = rec.records["overruns"]
        return {"records": int(ticks.size), "complete": rec.complete, "lost": rec.lost_total,
                "tick_gaps": gaps, "ticks_missing": missing,
                "overruns_during": int(ovr[-1] - ovr[0]) if ovr.size else 0,
                "torn_tail_bytes": rec.torn_tail_bytes}

    def report(self, elapsed_s: float, exit_code: int | None) -> dict:
        rep = self.rep
        mem = {}
        warm_t = min(60.0, elapsed_s * 0.2)
        for role, samples in rep.memory.items():
            arr = np.array(samples, float)
            base = arr[arr[:, 0] >= warm_t] if (arr[:, 0] >= warm_t).any() else arr[-1:]
            first, last = base[0], arr[-1]
            slope = float(np.polyfit(base[:, 0], base[:, 1], 1)[0]) if len(base) >= 3 else 0.0
            mem[role] = {"pid": rep.pids.get(role), "samples": len(arr),
                         "rss_start_mb": round(arr[0, 1] / 1024, 2), "rss_baseline_mb": round(first[1] / 1024, 2),
                         "rss_end_mb": round(last[1] / 1024, 2),
                         "growth_mb": round((last[1] - first[1]) / 1024, 2),
                         "anon_growth_mb": round((last[2] - first[2]) / 1024, 2),
                         "slope_mb_per_30min": round(slope * 1800 / 1024, 2),
                         "baseline_at_s": round(float(first[0]), 1)}
        clients = rep.clients
        windows = rep.windows
        tb = {"clients": len(clients), "messages": sum(c["messages"] for c in clients),
              "samples": sum(c["samples"] for c in clients), "dropped": sum(c["dropped"] for c in clients),
              "hub_lost": sum(c["lost"] for c in clients), "seq_gaps": sum(c["seq_gaps"] for c in clients),
              "messages_per_s_per_client": round(sum(c["messages"] for c in clients)
                                                 / max(1, len(clients)) / max(elapsed_s, 1e-9), 2),
              "per_client": clients}
        if exit_code != 0:
            rep.error(f"kneetune serve exited with {exit_code} at the end (expected 0)")
        log = self.log()
        for marker in ("Traceback", "THE CONTROLLER STOPPED", "restarting the server"):
            if marker in log:
                at = log.index(marker)
                rep.error(f"log: {log[at:at + 400]!r}")
        recording = self._recording()
        return {
            "minutes": round(elapsed_s / 60, 3), "clients": self.n_clients, "port": self.port,
            "memory": mem,
            "loop": {"window_s": self.window_s, "windows": windows,
                     "p99_first_window_us": windows[0]["period_err_us"]["p99"] if windows else None,
                     "p99_last_window_us": windows[-1]["period_err_us"]["p99"] if windows else None,
                     "p99_by_window_us": [w["period_err_us"]["p99"] for w in windows],
                     "overruns": sum(w["overruns"] for w in windows),
                     "ring_records_lost_by_this_reader": rep.ring_lost},
            "telemetry": tb, "recording": recording,
            "api": {"requests": rep.requests, "gain_changes": rep.gain_changes},
            "errors": len(rep.errors), "error_details": rep.errors,
        }


def soak(minutes: float, clients: int, data_dir: str | Path | None = None, **kw: Any) -> dict:
    """Run a soak and return its report (see the module docstring).

    Parameters
    ----------
    minutes : float
        Length of the loaded phase (start-up not counted), min.
    clients : int
        Telemetry websockets attached.
    data_dir : path or None
        Data directory of the served system; default a temporary one, removed afterwards.
    """
    tmp = None
    if data_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="kneetune-soak-")
        data_dir = tmp.name
    s = Soak(minutes, clients, Path(data_dir), **kw)
    try:
        s.start()
        elapsed = asyncio.run(s.run_load())
        code = s.stop()
        return s.report(elapsed, code)
    finally:
        s.stop()
        if tmp is not None:
            tmp.cleanup()


def main(args: argparse.Namespace) -> int:
    """``kneetune bench soak``."""
    out = soak(args.minutes, args.clients, args.data_dir)
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"soak: {out['minutes']} min, {out['clients']} websocket clients, errors: {out['errors']}")
    for role, m in out["memory"].items():
        print(f"  {role:10s} RSS {m['rss_baseline_mb']:7.1f} -> {m['rss_end_mb']:7.1f} MB "
              f"(growth {m['growth_mb']:+.2f} MB, anon {m['anon_growth_mb']:+.2f} MB)")
    lp = out["loop"]
    print(f"  loop period error p99: first window {lp['p99_first_window_us']} us, "
          f"last window {lp['p99_last_window_us']} us, overruns {lp['overruns']}")
    t = out["telemetry"]
    print(f"  telemetry: {t['messages']} messages, {t['dropped']} dropped, {t['hub_lost']} lost in the hub")
    for line in out["error_details"]:
        print(f"  error: {line}")
    return 0
