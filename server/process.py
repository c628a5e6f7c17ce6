"""The server process: uvicorn serving `server.app.create_app`, started by `server.supervisor`."""

from __future__ import annotations

import argparse
import os
import sys

import uvicorn

from controller.logs import configure, fields, logger
from controller.runtime.process import die_with_parent

from .app import create_app
from .settings import Settings


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m server.process")
    p.add_argument("--parent-pid", type=int)
    args = p.parse_args(argv)
    die_with_parent(args.parent_pid)
    settings = Settings()
    configure(log_dir=settings.data_dir)   # the console and <data dir>/kneetune.log, rotated
    logger("server").info(fields(event="start", process="server", pid=os.getpid(), port=settings.port))
    # X-Forwarded-For/-Proto are believed only from the proxy named by --forwarded-allow-ips
    # (uvicorn would otherwise believe them from loopback, and the login limit keys on the address)
    proxy = settings.forwarded_allow_ips.strip()
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="warning",
                proxy_headers=bool(proxy), forwarded_allow_ips=proxy or None, server_header=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
