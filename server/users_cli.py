"""``kneetune user add NAME --role ROLE [--data-dir DIR]``: create a dashboard account.

The password comes from a prompt (asked twice) or, when stdin is not a terminal, from its
first line; never from an argument, so it stays out of shell history and process lists.

The data directory is found as ``kneetune serve`` finds it (``--data-dir``, else
``$KNEETUNE_DATA_DIR``, else the user data directory: `server.settings.default_data_dir`). If
servers are running (`server.instances`) and none uses that directory, an account the server
would never see is refused when no directory was named, and warned about when one was.
"""

from __future__ import annotations

import argparse
import getpass
import os
import sys
from pathlib import Path

from controller.paths import default_data_dir
from sessions.store import open_store

from . import auth, instances
from .accounts import Accounts, UserExists


def _read_password() -> str | None:
    if not sys.stdin.isatty():
        return sys.stdin.readline().rstrip("\r\n")
    first = getpass.getpass("password: ")
    if getpass.getpass("again: ") != first:
        print("kneetune: the two passwords differ; nothing was created", file=sys.stderr)
        return None
    return first


def add(args: argparse.Namespace) -> int:
    """Create the account ``args.name`` with ``args.role`` in ``args.data_dir``'s store."""
    name = args.name.strip()
    if not name or len(name) > 64 or not all(c.isalnum() or c in "_.@-" for c in name):
        print("kneetune: a name is 1-64 letters, digits or _ . @ -", file=sys.stderr)
        return 2
    named = bool(args.data_dir or os.environ.get("KNEETUNE_DATA_DIR"))
    data_dir = Path(args.data_dir) if args.data_dir else default_data_dir()
    servers = instances.running()
    users = [s for s in servers if Path(s["data_dir"]) == data_dir.resolve()]
    if servers and not users:
        where = "; ".join(f"the server at {s['dashboard']} uses {s['data_dir']}" for s in servers)
        if not named:
            print(f"kneetune: nothing was created: {where}, not the default data directory {data_dir}. "
                  f"Run again with --data-dir {servers[0]['data_dir']} (or set KNEETUNE_DATA_DIR).", file=sys.stderr)
            return 2
        print(f"kneetune: note: {where}; it will not see an account in {data_dir} (start it with "
              f"--data-dir {data_dir} to use it)", file=sys.stderr)
    password = _read_password()
    if password is None:
        return 1
    problem = auth.check_password_rules(password)
    if problem:
        print(f"kneetune: {problem}; nothing was created", file=sys.stderr)
        return 1
    store = open_store(data_dir)
    try:
        user = Accounts(store).add_user(name, args.role, auth.hash_password(password))
    except UserExists as exc:
        print(f"kneetune: {exc}", file=sys.stderr)
        return 1
    store.audit("(console)", "user.add", None, {"name": user.name, "role": user.role}, applied=True)
    store.close()
    print(f"created {user.role} {user.name!r} in {data_dir}"
          + (f" (the data directory of the server at {users[0]['dashboard']})" if users else ""))
    return 0
