"""The `kneetune` command line.

Argument definitions live here (cheap to import, so ``--help`` is instant); each subcommand's
work lives in the module named beside it and is imported only when that subcommand runs.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: Control modes (sessions.protocol.MODES) and the virtual patient's subjects, spelled out so
#: that ``--help`` imports nothing heavy.
CONTROL_MODES = ("viscimp", "neurimp", "neurimp+humrac", "viscimp+humrac")
SUBJECTS = ("S1", "S2", "A")
SIM_PLANTS = ("patient", "replay")


def _target(parser: argparse.ArgumentParser, spec: str) -> None:
    parser.set_defaults(_run=spec)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="kneetune",
        description="Tune an active knee exoprosthesis (Pagel et al. 2017 controller) from a browser.",
    )
    sub = p.add_subparsers(title="subcommands", metavar="COMMAND", required=True)

    serve = sub.add_parser("serve", help="run the controller, recorder and dashboard (simulator by default)")
    plant = serve.add_mutually_exclusive_group()
    plant.add_argument("--sim", action="store_true", help="drive the simulated patient (default)")
    plant.add_argument("--hardware", metavar="PROFILE", help="drive the ANGELAA hardware described by PROFILE (JSON)")
    serve.add_argument("--sim-plant", choices=SIM_PLANTS, default="patient",
                       help="what --sim drives: the closed-loop virtual patient on MuJoCo (default), or "
                            "'replay': the older walking simulator whose thigh replays Winter's stride")
    serve.add_argument("--subject", choices=SUBJECTS, default="S1",
                       help="the virtual patient's body: the paper's subjects (default S1, 1.78 m / 85 kg)")
    serve.add_argument("--host", default="127.0.0.1", help="address the dashboard listens on (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8000, help="dashboard port (default 8000)")
    serve.add_argument("--viser-port", type=int, default=8081, help="port of the 3D view (default 8081, loopback)")
    serve.add_argument("--viser-host", help="address the 3D view listens on (default 127.0.0.1: it has no login)")
    serve.add_argument("--data-dir", help="data directory (default $KNEETUNE_DATA_DIR, else the user data dir)")
    serve.add_argument("--forwarded-allow-ips", metavar="ADDRS",
                       help="addresses of a reverse proxy whose X-Forwarded-For/-Proto headers are believed "
                            "(comma-separated; default: none, the peer address is the client)")
    serve.add_argument("--allowed-host", action="append", metavar="NAME",
                       help="a further name the dashboard is opened by (Host header); repeatable")
    serve.add_argument("--disk-warn-mb", type=float, metavar="MB",
                       help="warn when the data disk has less free (default 2000 MB, about 2.5 h of recording)")
    serve.add_argument("--trial-min-mb", type=float, metavar="MB",
                       help="refuse to start a trial with less free on the data disk (default 200 MB)")
    _target(serve, "server.supervisor:main")

    user = sub.add_parser("user", help="manage dashboard accounts")
    usub = user.add_subparsers(metavar="ACTION", required=True)
    uadd = usub.add_parser("add", help="add an account (password from a prompt or stdin)")
    uadd.add_argument("name")
    uadd.add_argument("--role", required=True, choices=["admin", "therapist", "viewer"])
    uadd.add_argument("--data-dir")
    _target(uadd, "server.users_cli:add")

    rep = sub.add_parser("reproduce", help="reproduce the paper's simulation study (Table II, Fig. 3, Fig. 4)")
    rep.add_argument("--json", action="store_true", help="print the results as JSON")
    rep.add_argument("--out", metavar="DIR", help="write the figures (PNG, SVG) into DIR")
    rep.add_argument("--height", type=float, default=1.80, help="body height, m (default 1.80)")
    rep.add_argument("--mass", type=float, default=85.0, help="body mass, kg (default 85)")
    rep.add_argument("--seed", type=int, default=7, help="seed of the single-seed view and figures (default 7)")
    rep.add_argument("--seeds", type=int, default=10,
                     help="perturbation draws of the over-seeds table, seeds 0..N-1 (default 10; 0: skip)")
    rep.add_argument("--perturbation", choices=["paper", "band"], default="paper",
                     help="paper: three 15 Nm sinusoids up to 100 Hz, 36 Nm peak (default); band: the 8-30 Hz "
                          "multisine of 15 Nm RMS, for comparison")
    rep.add_argument("--loads", choices=["inverse_dynamics", "measured"], default="inverse_dynamics",
                     help="hip loads: consistent with the reference by inverse dynamics (default), or Winter's A.5")
    rep.add_argument("--clme", choices=["given", "paper"], default="given",
                     help="HuMRAC's reference: theta_phys given (the paper's simulation, default) or the paper's CLME "
                          "estimate from the sound leg (mlp_paper)")
    _target(rep, "controller.sim.reproduce:main")

    clme = sub.add_parser("clme", help="the CLME reference estimator")
    csub = clme.add_subparsers(metavar="ACTION", required=True)
    ceval = csub.add_parser("evaluate", help="held-out error of every estimator by speed band (from the gait data)")
    ceval.add_argument("--json", action="store_true", help="print the results as JSON")
    ceval.add_argument("--data", metavar="DIR", help="directory with the gait CSVs (default: the package copy)")
    _target(ceval, "controller.models.clme_train:evaluate_main")

    simu = sub.add_parser("simulate", help="one offline walk of the virtual patient; prints its gait metrics")
    simu.add_argument("--mode", default="neurimp", choices=CONTROL_MODES, help="control mode (default neurimp)")
    simu.add_argument("--seconds", type=float, default=60.0, help="walking time, s (default 60)")
    body = simu.add_mutually_exclusive_group()
    body.add_argument("--subject", choices=SUBJECTS,
                      help="one of the paper's subjects: S1 1.78 m / 85 kg, S2 1.78 m / 60 kg, A 1.86 m / 75 kg "
                           "(default S1)")
    body.add_argument("--height", type=float, metavar="M", help="body height, m (with --mass)")
    simu.add_argument("--mass", type=float, metavar="KG", help="body mass, kg (with --height)")
    simu.add_argument("--seed", type=int, default=0, help="seed of variability and sensor noise (default 0)")
    simu.add_argument("--gains", metavar="FILE",
                      help='gain schedule change as JSON, the body PUT /api/gains takes, e.g. {"state4": {"B": 0.02}}')
    simu.add_argument("--speed", type=float, metavar="M_S", help="walking speed, m/s (default: the patient's)")
    simu.add_argument("--json", action="store_true", help="print the metrics as JSON")
    simu.add_argument("--plot", metavar="FILE.png", help="draw the walk: a stick-figure strip of one stride and the "
                                                        "joint curves against the normative band")
    simu.add_argument("--clme", choices=["default", "paper"], default="default",
                      help="HuMRAC's CLME reference: the default estimator (mlp) or the paper's (sound leg only)")
    _target(simu, "controller.sim.cli:simulate")

    tune = sub.add_parser("tune", help="suggested gains: search the per-state gains on the virtual patient")
    tune.add_argument("--mode", default="neurimp", choices=CONTROL_MODES, help="control mode (default neurimp)")
    tbody = tune.add_mutually_exclusive_group()
    tbody.add_argument("--subject", choices=SUBJECTS, help="one of the paper's subjects (default S1)")
    tbody.add_argument("--height", type=float, metavar="M", help="body height, m (with --mass)")
    tune.add_argument("--mass", type=float, metavar="KG", help="body mass, kg (with --height)")
    tune.add_argument("--evaluations", type=int, default=200, metavar="N", help="candidates to score (default 200)")
    tune.add_argument("--seeds", type=int, default=2, metavar="K",
                      help="walks per candidate, across the +-5 %% band of height and mass (default 2)")
    tune.add_argument("--heldout-seeds", type=int, default=3, metavar="K",
                      help="held-out walks re-scoring the start and the proposal (default 3)")
    tune.add_argument("--seconds", type=float, default=30.0, help="walking time of a tuning walk, s (default 30)")
    tune.add_argument("--heldout-seconds", type=float, default=60.0, help="of a held-out walk, s (default 60)")
    tune.add_argument("--start", metavar="FILE", help="start schedule as JSON (a change over Table I, or the body "
                                                      "PUT /api/gains takes); default Table I")
    tune.add_argument("--thresholds", action="store_true", help="also vary the set-points and exit thresholds")
    tune.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: all cores)")
    tune.add_argument("--ray", metavar="ADDRESS",
                      help="run the walks as Ray tasks on the cluster at ADDRESS (host:port, or 'local'); "
                           "needs pip install 'kneetune[cluster]'")
    tune.add_argument("--sampler-seed", type=int, default=0, help="seed of the CMA-ES sampler (default 0)")
    tune.add_argument("--study", metavar="NAME", help="study name; an existing study of this name resumes")
    tune.add_argument("--storage", metavar="URL", help="optuna storage (default sqlite:///DATA_DIR/tuning.db)")
    tune.add_argument("--no-storage", action="store_true", help="keep the study in memory only")
    tune.add_argument("--data-dir", help="data directory (default $KNEETUNE_DATA_DIR, else the user data dir)")
    tune.add_argument("--out", metavar="FILE", help="write the proposal as the body PUT /api/gains takes")
    tune.add_argument("--json", action="store_true", help="print the whole result as JSON")
    _target(tune, "controller.tune.cli:tune")

    bench = sub.add_parser("bench", help="measure speed: tick, sim, loop, soak")
    bsub = bench.add_subparsers(metavar="WHAT", required=True)
    btick = bsub.add_parser("tick", help="per-tick cost of step() for each impedance model")
    btick.add_argument("--ticks", type=int, default=200_000)
    btick.add_argument("--json", action="store_true")
    _target(btick, "controller.bench.tick:tick")
    bsim = bsub.add_parser("sim", help="real-time factor of the simulated patient (and of the replay simulator)")
    bsim.add_argument("--seconds", type=float, default=20.0, help="simulated seconds (default 20)")
    bsim.add_argument("--json", action="store_true")
    _target(bsim, "controller.bench.tick:sim")
    bloop = bsub.add_parser("loop", help="timing of the real 1 kHz loop on this machine")
    bloop.add_argument("--seconds", type=float, default=10.0)
    bloop.add_argument("--plant", default="sim", choices=["sim", "replay", "emulated"],
                       help="the simulated patient (default), the replay walking simulator, or the hardware "
                            "plant on the device emulators")
    bloop.add_argument("--with-reader", action="store_true", help="attach a telemetry reader process")
    bloop.add_argument("--json", action="store_true")
    _target(bloop, "controller.bench.tick:loop")
    btune = bsub.add_parser("tune", help="evaluation rate of a tuning study by engine and worker count")
    btune.add_argument("--evaluations", type=int, default=48, metavar="N", help="candidates per run (default 48)")
    btune.add_argument("--workers", default="1,2", help="local worker counts to measure (default 1,2)")
    btune.add_argument("--ray", metavar="ADDRESS", help="also measure on this Ray cluster ('local': start one)")
    btune.add_argument("--json", action="store_true", help="print one line of JSON")
    _target(btune, "controller.bench.tune:tune")
    bjob = bsub.add_parser("job", help="a dashboard suggested-gains job beside the 1 kHz loop: its cost to the "
                                       "loop and the API, and its time")
    bjob.add_argument("--evaluations", type=int, default=26, help="candidates of the job (default 26)")
    bjob.add_argument("--idle-s", type=float, default=20.0, help="seconds measured before the job (default 20)")
    bjob.add_argument("--json", action="store_true", help="print the result as JSON only")
    _target(bjob, "server.bench.job:bench")
    bestop = bsub.add_parser("estop", help="e-stop and status latency while several session reports are built")
    bestop.add_argument("--builds", type=int, default=6, help="report builds started at once (default 6)")
    bestop.add_argument("--notes", type=int, default=2000, help="note edits before the builds (default 2000)")
    bestop.add_argument("--trial-s", type=float, default=5.0, help="seconds of the recorded trial (default 5)")
    bestop.add_argument("--idle-s", type=float, default=10.0, help="seconds timed before the builds (default 10)")
    bestop.add_argument("--json", action="store_true", help="print one line of JSON")
    _target(bestop, "server.bench.estop:bench")
    brep = bsub.add_parser("report", help="time of the session report (6 simulated trials x 2 min)")
    brep.add_argument("--trial-seconds", type=float, default=120.0, help="walking time per trial (default 120)")
    brep.add_argument("--lang", default="en", choices=["en", "de"], help="language of the report (default en)")
    brep.add_argument("--json", action="store_true", help="print JSON (the only output; for symmetry)")
    _target(brep, "sessions.bench:report")
    brec = bsub.add_parser("recorder", help="CPU share of the recorder process at 1 kHz")
    brec.add_argument("--seconds", type=float, default=20.0, help="measured seconds (default 20)")
    _target(brec, "sessions.bench:recorder")
    bstream = bsub.add_parser("stream", help="telemetry stream to N dashboard clients: rate, latency, CPU")
    bstream.add_argument("--clients", type=int, default=3)
    bstream.add_argument("--seconds", type=float, default=20.0)
    bstream.add_argument("--json", action="store_true")
    _target(bstream, "server.bench.stream:main")
    bsoak = bsub.add_parser("soak", help="a whole kneetune serve under load: memory, loop timing, telemetry, errors")
    bsoak.add_argument("--minutes", type=float, default=30.0, help="loaded minutes (default 30)")
    bsoak.add_argument("--clients", type=int, default=4, help="telemetry websockets attached (default 4)")
    bsoak.add_argument("--data-dir", help="data directory of the served system (default: a temporary one)")
    bsoak.add_argument("--json", action="store_true")
    _target(bsoak, "server.bench.soak:main")

    emu = sub.add_parser("emulate", help="emulate the ANGELAA board and six IMUs on pseudo-terminals")
    emu.add_argument("--dir", default="/tmp/kneetune-emulated",
                     help="directory of the port symlinks and profile.json (default /tmp/kneetune-emulated)")
    emu.add_argument("--faults", metavar="SPEC",
                     help="faults to inject: device:kind[:count[:duration_s]][@t_s],... "
                          "(kinds: drop, bad_checksum, wrong_length, stall, stuck, garbage, unplug, jitter)")
    emu.add_argument("--stand", action="store_true", help="quiet standing instead of walking")
    emu.add_argument("--physics", default="patient", choices=["patient", "walking", "replay"],
                     help="what moves the knee: the virtual patient driven by the actuator's torque "
                          "(default), the older walking simulator (thigh replayed from Winter's stride, "
                          "knee driven by the torque), or Winter's recorded stride played back whatever "
                          "the torque")
    _target(emu, "controller.hw.cli:emulate")
    ports = sub.add_parser("ports", help="list serial ports (for the hardware profile)")
    _target(ports, "controller.hw.cli:ports")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    module, func = args._run.split(":")
    try:
        run = getattr(importlib.import_module(module), func)  # the subcommand named by a string, imported lazily
    except (ImportError, AttributeError) as exc:
        print(f"kneetune: this command is not available in this build ({exc})", file=sys.stderr)
        return 2
    return int(run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
