"""The control law of Pagel et al. (2017): pure, allocation-free once compiled.

- `params`: the frozen, validated parameters (gains per degree, limits, HuMRAC).
- `frames`: `SensorFrame` and `Command`, the tick's input and output records.
- `fsm` (Table I), `impedance` (eq. 1-4), `dynamics` (the leg's equations of motion),
  `humrac` (eq. 5-16), `clme` (the reference knee angle from the other segments), `safety`
  (every limit, in one place).
- `tick`: ``step(state, frame, cfg)``, the whole tick; `compile_config` and `TickState`.
- `jit`: numba's ``njit`` with a type, for HuMRAC's compiled kernels.

The tick's entry points are importable from here: ``from controller.law import step``.
"""

from .tick import TickConfig, TickState, compile_config, step

__all__ = ["TickConfig", "TickState", "compile_config", "step"]
