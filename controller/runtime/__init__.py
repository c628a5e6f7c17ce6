"""The runtime around the control law: the 1 kHz loop and the process that owns the plant.

- `plant`: the `Plant` protocol every simulator and the hardware implement, and the capabilities
  a plant may add (`Tareable`, `TorqueTracking`, `HasDefaultConfig`), checked once.
- `ipc`: the shared-memory segment (header, telemetry ring, command mailbox).
- `commands`: the mailbox's operations, one table for both ends.
- `loop`: the real-time loop (``Loop``) running ``controller.law.step`` at 1 kHz.
- `process`: ``python -m controller.runtime.process``, the controller process.
"""
