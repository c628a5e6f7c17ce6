"""The controller's benchmarks, run as ``kneetune bench tick|sim|loop|tune``: `tick` (the control law, the
simulators' real-time factor, the 1 kHz loop), `sim` (the plants' speed), `tune` (a tuning study)."""
