"""Results the suite pins across machines, recomputed here as an older x86-64 would compute them.

A user's machine has another CPU, BLAS build and SIMD level. This one can imitate the differences
that matter (docs/clme.md, "Reproducible on any machine"): OpenBLAS's oldest x86-64 kernels
(``OPENBLAS_CORETYPE=Prescott``), numpy without its dispatched SIMD loops
(``NPY_DISABLE_CPU_FEATURES``), glibc's libm without its AVX2/FMA variants (``GLIBC_TUNABLES``) and
numba compiling for a generic x86-64 (``NUMBA_CPU_NAME=generic``). A figure that a test compares
with a shipped file is computed in a subprocess under all of them and compared with this process's
to the tolerance that test uses, so a difference between machines shows up here first.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

FIT = """
import json, sys
import numpy as np
from controller.models import clme_train as T
curves = T.load_curves()
x = np.vstack([c.inputs for c in curves])
out = {}
for name, train in (("all", curves), ("held_out_slow", T.held_out_train(curves, curves[1]))):
    angle, vel = T.predict(T.fit(train, "mlp"), x)
    out[name] = [angle.tolist(), vel.tolist()]
json.dump(out, sys.stdout)
"""


def _older_x86_64() -> dict[str, str]:
    from numpy._core import _multiarray_umath as m

    env = {"OPENBLAS_CORETYPE": "Prescott", "GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX512F,-AVX2,-FMA,-AVX",
           "NUMBA_CPU_NAME": "generic"}
    simd = [f for f in m.__cpu_dispatch__ if m.__cpu_features__.get(f)]
    if simd:
        env["NPY_DISABLE_CPU_FEATURES"] = ",".join(simd)
    return env


def _fits(extra_env: dict[str, str]) -> dict:
    env = {**os.environ, **extra_env, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", FIT], env=env, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="the kernels named are x86-64's")
def test_clme_mlp_fit_is_the_same_on_an_older_x86_64():
    here, older = _fits({}), _fits(_older_x86_64())
    for name in here:
        for a, b, unit in zip(here[name], older[name], ("deg", "deg/s"), strict=True):
            d = float(np.max(np.abs(np.subtract(a, b))))
            # test_clme.py compares a fresh fit with the shipped file within 1e-3
            assert d < 1e-3, f"{name}: the fit moved by {d:.2g} {unit} under {_older_x86_64()}"
