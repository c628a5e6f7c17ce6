"""Where the walks of a study run: this process, a local process pool, or a Ray cluster.

Every engine maps `controller.tune.objective.evaluate` over a list of walk tasks and returns the
results in the tasks' order; the study does not know which engine ran them, and a walk's result
does not depend on it.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any, Protocol

from ..errors import KneetuneError
from .objective import _VERSION, evaluate


class Engine(Protocol):
    name: str
    workers: int

    def map(self, tasks: list[dict[str, Any]]) -> list[dict[str, Any]]: ...

    def close(self) -> None: ...


class InProcess:
    """One worker: the walks run here, one after another."""

    name = "in-process"
    workers = 1

    def map(self, tasks):
        return [evaluate(t) for t in tasks]

    def close(self) -> None:
        pass


def _exit_with(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(1.0)
    os._exit(1)


def _init_worker(nice: int, parent_pid: int) -> None:
    # a pool worker outlives a killed parent (it waits on its queue): this ends it within seconds
    threading.Thread(target=_exit_with, args=(parent_pid,), daemon=True).start()
    if nice:
        os.nice(nice)


class LocalPool:
    """``workers`` spawned processes (fresh interpreters: no inherited threads or MuJoCo state)."""

    name = "local"

    def __init__(self, workers: int, nice: int = 0):
        self.workers = workers
        self._pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                         initargs=(nice, os.getpid()))

    def map(self, tasks):
        return list(self._pool.map(evaluate, tasks))

    def close(self) -> None:
        self._pool.shutdown(cancel_futures=True)


class RayCluster:
    """Ray tasks on the cluster at ``address`` (``"local"``: start a Ray instance on this machine).

    Every node needs the same kneetune installed; a result from another version is refused.
    """

    name = "ray"

    def __init__(self, address: str):
        try:
            import ray
        except ImportError:
            raise KneetuneError("--ray needs Ray: pip install 'kneetune[cluster]'") from None
        self._ray = ray
        self._owner = not ray.is_initialized()
        if self._owner:
            try:
                ray.init(address=None if address == "local" else address, include_dashboard=False,
                         log_to_driver=False, configure_logging=False)
            except Exception as exc:  # Ray raises ConnectionError, RuntimeError, its own AuthenticationError
                raise KneetuneError(f"cannot reach the Ray cluster at {address}: {exc} (is the head running, "
                                    "and RAY_AUTH_TOKEN_PATH set to the cluster's token?)") from None
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        self._remote = ray.remote(num_cpus=1)(evaluate)

    def map(self, tasks):
        out = self._ray.get([self._remote.remote(t) for t in tasks])
        for r in out:
            if r["version"] != _VERSION:
                raise KneetuneError(f"a Ray worker runs kneetune {r['version']}, this driver {_VERSION}: "
                                    "install the same version on every node")
        return out

    def close(self) -> None:
        if self._owner:
            self._ray.shutdown()


@contextmanager
def engine(workers: int | None = None, ray_address: str | None = None, nice: int = 0) -> Iterator[Engine]:
    """The engine for ``workers`` (None: all cores) or a Ray cluster at ``ray_address``; closed on exit."""
    if ray_address:
        e: Engine = RayCluster(ray_address)
    else:
        n = workers or os.cpu_count() or 1
        e = InProcess() if n == 1 else LocalPool(n, nice)
    try:
        yield e
    finally:
        e.close()
