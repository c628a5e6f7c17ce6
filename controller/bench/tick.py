"""Benchmarks behind ``kneetune bench ...``; each prints JSON and asserts nothing."""

from __future__ import annotations

import gc
import json
import math
import random
import time


def _percentiles_us(samples_ns: list[int]) -> dict:
    s = sorted(samples_ns)
    n = len(s)

    def q(p: float) -> float:
        return round(s[min(n - 1, int(p * n))] / 1000.0, 3)

    return {"p50_us": q(0.50), "p99_us": q(0.99), "p999_us": q(0.999), "max_us": round(s[-1] / 1000.0, 3)}


def _gait_frames(n: int, seed: int = 1):
    """``n`` varied frames: a knee cycling through stance and swing, with noise and rare faults."""
    from ..law.frames import SensorFrame

    rng = random.Random(seed)
    frames = []
    prev = 5.0
    for i in range(n):
        phase = (i % 1100) / 1100.0
        if phase < 0.6:
            theta = 5 + 10 * math.sin(2 * math.pi * phase * 2)
        else:
            theta = 60 * math.sin(math.pi * (phase - 0.6) / 0.4)
        dtheta = (theta - prev) * 1000.0
        prev = theta
        f = SensorFrame()
        f.t_ns = f.knee_t_ns = f.imu_t_ns = i * 1_000_000
        f.knee_angle_deg = theta + rng.gauss(0, 0.2)
        f.knee_velocity_deg_s = dtheta + rng.gauss(0, 2)
        f.thigh_angle_deg = 90 + 20 * math.cos(2 * math.pi * phase)
        f.thigh_velocity_deg_s = -20 * 2 * math.pi * math.sin(2 * math.pi * phase)
        f.sound_thigh_angle_deg = 90 + 20 * math.cos(2 * math.pi * (phase + 0.5))
        f.sound_shank_angle_deg = f.sound_thigh_angle_deg - 20
        f.reference_knee_angle_deg = theta
        f.reference_knee_velocity_deg_s = dtheta
        if rng.random() < 0.001:
            f.knee_angle_deg = math.nan
        frames.append(f)
    return frames


def tick_cost(model: str, ticks: int = 200_000, humrac: bool = False) -> dict:
    """Per-tick cost of `controller.law.step` for one impedance model, in microseconds."""
    from ..law import TickState, compile_config, step
    from ..law.params import ControllerConfig, GainSchedule

    cfg = compile_config(ControllerConfig(schedule=GainSchedule(impedance=model), humrac_enabled=humrac))
    st = TickState(cfg, 5.0)
    frames = _gait_frames(11_000)
    nf = len(frames)
    for i in range(5000):                       # warm-up
        step(st, frames[i % nf], cfg)
    samples = [0] * ticks
    clock = time.perf_counter_ns
    gc.collect()
    gc.disable()
    try:
        for i in range(ticks):
            f = frames[i % nf]
            t0 = clock()
            step(st, f, cfg)
            samples[i] = clock() - t0
    finally:
        gc.enable()
    return {**_percentiles_us(samples), "ticks": ticks}


def tick(args) -> int:
    """``kneetune bench tick``: step() cost per impedance model (and with HuMRAC, once it exists)."""
    out = {m: tick_cost(m, args.ticks) for m in ("viscimp", "neurimp")}
    try:
        from ..law import humrac  # noqa: F401
    except ImportError:
        pass
    else:
        for m in ("viscimp", "neurimp"):
            out[f"{m}_humrac"] = tick_cost(m, args.ticks, humrac=True)
    if args.json:
        print(json.dumps(out))
    else:
        for name, r in out.items():
            print(f"{name:16s} p50 {r['p50_us']:7.2f} us   p99 {r['p99_us']:7.2f} us   p99.9 {r['p999_us']:7.2f} us")
    return 0


# ---------------------------------------------------------------------------------------------
# kneetune bench loop (controller/runtime/loop.py, controller/runtime/ipc.py)
# ---------------------------------------------------------------------------------------------

def loop_reader() -> None:
    """A telemetry reader that behaves like the web server: every 10 ms, read and JSON-encode.

    Run as ``python -c 'from controller.bench.tick import loop_reader; loop_reader()' SEGMENT``; on
    SIGTERM it prints ``{"received", "lost", "batches"}`` as JSON and exits.
    """
    import signal
    import sys

    from ..runtime.ipc import RingReader, Segment

    seg = Segment.attach(sys.argv[1])
    reader = RingReader(seg, start="oldest")
    done = []
    signal.signal(signal.SIGTERM, lambda *_: done.append(1))
    received = lost = batches = 0
    while not done:
        b = reader.read_new()
        received += b.records.size
        lost += b.lost
        batches += 1
        json.dumps(b.records.tolist())
        time.sleep(0.010)
    b = reader.read_new()
    print(json.dumps({"received": received + b.records.size, "lost": lost + b.lost, "batches": batches}),
          flush=True)


def loop(args) -> int:
    """``kneetune bench loop``: the real 1 kHz loop with the real plant; timing as JSON.

    The loop runs in this process exactly as in the controller process (warm-up, real-time
    set-up, frozen heap, telemetry ring published every tick); ``--with-reader`` attaches a
    reader process that polls the ring like the web server does.
    """
    import subprocess
    import sys

    from ..runtime import loop as rt
    from ..runtime.ipc import Segment
    from ..runtime.process import make_plant

    ticks = max(2, round(args.seconds * 1e9 / rt.PERIOD_NS))
    if args.plant == "emulated":
        plant, config, cleanup = make_plant("hardware-emulated")
    else:
        plant, config, cleanup = make_plant("sim", sim_plant="patient" if args.plant == "sim" else "replay")
    seg = Segment.create()
    reader = lp = None
    try:
        if args.with_reader:
            reader = subprocess.Popen(
                [sys.executable, "-c", "from controller.bench.tick import loop_reader; loop_reader()", seg.name],
                stdout=subprocess.PIPE, text=True)
        lp = rt.Loop(plant, config, seg, stats=rt.TimingStats(ticks + 1))
        lp.start_plant()
        lp.warm()
        status = rt.enter_realtime()
        rt.freeze_heap()
        try:
            stats = lp.run(max_ticks=ticks)
        finally:
            rt.leave_realtime()
            gc.enable()
        out = stats.summary()
        out["rt_priority"] = status.fifo
        out["rt"] = {"fifo": status.fifo, "cpu": status.cpu, "mlocked": status.mlocked,
                     "warnings": status.warnings}
        out["plant"] = args.plant
        torque_loop = lp.capabilities.torque_loop
        if torque_loop is not None:          # the series-elastic torque loop of the hardware plant
            out["torque_tracking"] = torque_loop.torque_tracking()
        if reader is not None:
            reader.terminate()
            text, _ = reader.communicate(timeout=10)
            out["reader"] = json.loads(text.strip().splitlines()[-1]) if text.strip() else None
    finally:
        if reader is not None and reader.poll() is None:
            reader.kill()
            reader.wait()
        if lp is not None:
            lp.stop_plant()
        del lp
        cleanup()
        seg.close()
        seg.unlink()
    if args.json:
        print(json.dumps(out))
    else:
        e, lt, c = out["period_err_us"], out["late_pct"], out["compute_us"]
        print(f"{out['ticks']} ticks at {out['achieved_hz']} Hz (real-time priority: {out['rt_priority']})")
        print(f"period error  p50 {e['p50']} us  p99 {e['p99']} us  p99.9 {e['p999']} us  max {e['max']} us")
        print(f"late > 250 us {lt['gt_250us']} %   late > 1 ms {lt['gt_1ms']} %   overruns {out['overruns']}")
        print(f"compute (read + step + write)  p50 {c['p50']} us  p99 {c['p99']} us")
        for w in out["rt"]["warnings"]:
            print(f"warning: {w}")
    return 0


# ---------------------------------------------------------------------------------------------
# kneetune bench sim (controller/bench/sim.py owns the measurement)
# ---------------------------------------------------------------------------------------------

def sim(args) -> int:
    """``kneetune bench sim``: real-time factor of the virtual patient, then of the replay simulator."""
    from .sim import realtime_factor

    out = {name: realtime_factor(args.seconds, plant=name) for name in ("patient", "replay")}
    if args.json:
        print(json.dumps(out))
    else:
        for name, r in out.items():
            print(f"{name:8s} real-time factor {r['realtime_factor']:6.0f}x ({r['us_per_tick']:.2f} us per tick: "
                  f"plant {r['plant_us_per_tick']:.2f}, step() {r['step_us_per_tick']:.2f}; target {r['target']})")
    return 0
