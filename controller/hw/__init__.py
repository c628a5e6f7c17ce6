"""ANGELAA hardware: the Yost 3-Space driver, the knee-board protocol, the plant, emulators.

- `controller.hw.yost`: Yost binary protocol 2.0 codec and sensor driver.
- `controller.hw.kneeboard`: the knee-board protocol (COBS, CRC-16/CCITT-FALSE), docs/board-protocol.md.
- `controller.hw.angelaa`: `AngelaaHardware`, the `Plant` over those ports, with the PI
  torque loop on the series-elastic actuator; also `Tareable` (the IMUs' static calibration)
  and `TorqueTracking` (`AngelaaHardware.torque_tracking` reports the loop's error).
- `controller.hw.board_link`: `BoardLink`, the knee board's serial link and its HELLO handshake.
- `controller.hw.reconnect`: `Reconnector`, the thread that reopens the plant's lost ports.
- `controller.hw.tare`: `apply_static_tare`, the checks and application of the IMUs' static tare.
- the series-elastic actuator's physics and the PI torque loop are in `controller.sea`, shared
  with the virtual patient.
- `controller.hw.estimation`: segment inclination, gait events and the static tare from the IMUs.
- `controller.hw.profile`: the validated hardware profile.
- `controller.hw.emulators`: the devices, emulated on real pseudo-terminals, with faults.
- `controller.hw.testing`: `emulated_plant` (the plant on the emulators) and
  `measure_torque_step`, for tests and benchmarks.
- `controller.hw.cli`: ``kneetune emulate`` and ``kneetune ports``.
"""
