"""numba's ``njit`` with a type, so that a compiled kernel keeps its signature for the type checker.

numba ships no type information: to mypy ``numba.njit`` is ``Any``, and a function it decorates
would lose its signature. `njit` returns numba's dispatcher typed as the function it compiles,
which it is called like.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])


def njit(*, cache: bool = False) -> Callable[[F], F]:
    """``numba.njit(cache=cache)``, typed."""

    def compile_kernel(fn: F) -> F:
        return cast(F, numba.njit(cache=cache)(fn))

    return compile_kernel
