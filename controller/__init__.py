"""The 1 kHz side of kneetune: the control law, its runtime, the simulators and the hardware drivers."""

from .numba_cache import configure as _configure_numba_cache

_configure_numba_cache()
