"""Accounts and browser sessions: argon2 hashes, session cookies, CSRF, login rate limit, setup link.

* Passwords are hashed with argon2id (`argon2-cffi` defaults); a login against an unknown
  name still spends one hash, so response time does not tell which names exist.
* A login sets ``kneetune_session`` (HttpOnly, SameSite=Strict, Path=/). The store keeps only
  the token's SHA-256.
* Every mutating request must carry the session's CSRF token in ``X-CSRF-Token`` and, if the
  browser sends an ``Origin``, that origin must be the dashboard's own ``scheme://host:port``;
  the ``Host`` itself must name this server (`host_allowed`, checked for every request by
  `server.limits`), so a rebound DNS name gets nowhere.
* Failed logins are counted per client address and per account name in a sliding window, for
  browsers the account never logged in from. A successful login leaves a signed device cookie
  (``kneetune_device``, `DeviceKeys`): from that browser the right password is admitted even
  while strangers hold the account's window full, and only that browser's own failures count.
* While no account exists, a one-time setup token (printed on the server's console only)
  lets the first admin be created from the browser.
"""

from __future__ import annotations

import base64
import contextlib
import functools
import hashlib
import hmac
import ipaddress
import os
import secrets
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlsplit

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError

from controller.logs import console, logger

from .accounts import Accounts, LoginSession, User

COOKIE_NAME = "kneetune_session"
DEVICE_COOKIE = "kneetune_device"
#: Accounts a device cookie remembers (the browser of a shared clinic laptop).
DEVICE_NAMES_MAX = 6
#: Length of the device cookies' HMAC key, bytes; a shorter ``device.key`` is replaced.
DEVICE_KEY_BYTES = 32
CSRF_HEADER = "X-CSRF-Token"
#: Rank of each role: a route that needs a rank admits every role at or above it.
ROLE_RANK = {"viewer": 0, "therapist": 1, "admin": 2}
PASSWORD_MIN_CHARS = 8
PASSWORD_MAX_CHARS = 256

_hasher = PasswordHasher()
_DUMMY_HASH = _hasher.hash(secrets.token_urlsafe(16))

log = logger("server")


def hash_password(password: str) -> str:
    """argon2id hash of ``password``."""
    return _hasher.hash(password)


def check_password_rules(password: str) -> str | None:
    """Why ``password`` is unacceptable, or None."""
    if len(password) < PASSWORD_MIN_CHARS:
        return f"the password must have at least {PASSWORD_MIN_CHARS} characters"
    if len(password) > PASSWORD_MAX_CHARS:
        return f"the password must have at most {PASSWORD_MAX_CHARS} characters"
    return None


def authenticate(accounts: Accounts, name: str, password: str) -> User | None:
    """The account if ``password`` is right, else None (constant work for unknown names)."""
    found = accounts.user_with_hash(name)
    if found is None:
        with contextlib.suppress(VerificationError):
            _hasher.verify(_DUMMY_HASH, password)
        return None
    user, stored = found
    try:
        _hasher.verify(stored, password)
    except (VerificationError, InvalidHashError):
        return None
    if _hasher.check_needs_rehash(stored):
        accounts.set_password_hash(user.id, hash_password(password))
    return user


def open_session(accounts: Accounts, user: User, ttl_s: float) -> tuple[str, str]:
    """Start a browser session for ``user`` lasting ``ttl_s`` seconds; returns (cookie token, CSRF token)."""
    token = secrets.token_urlsafe(32)
    csrf = secrets.token_urlsafe(24)
    accounts.add_login_session(token, user.id, csrf, ttl_s)
    return token, csrf


def session_of(accounts: Accounts, token: str | None) -> LoginSession | None:
    """The live session of a cookie token, or None."""
    if not token or len(token) > 128:
        return None
    return accounts.login_session(token)


def role_allows(role: str, needed: str) -> bool:
    """True if ``role`` may do what needs ``needed``."""
    return ROLE_RANK.get(role, -1) >= ROLE_RANK[needed]


def csrf_ok(session: LoginSession, header_value: str | None) -> bool:
    """True if the request's CSRF header matches the session's token."""
    if not header_value:
        return False
    return hmac.compare_digest(session.csrf_token.encode(), header_value.encode())


def _split_host(host: str) -> tuple[str, int | None] | None:
    try:
        parts = urlsplit("//" + host)
        return (parts.hostname or "").lower(), parts.port
    except ValueError:
        return None


def origin_ok(origin: str | None, host: str | None, scheme: str = "http") -> bool:
    """True if there is no ``Origin`` header or it is exactly ``scheme://host`` of this request.

    ``scheme`` is the request's (``ws``/``wss`` count as ``http``/``https``); a dashboard served
    over http does not accept an https origin, nor the reverse.
    """
    if origin is None:
        return True
    if origin == "null" or not host:
        return False
    web = {"ws": "http", "wss": "https"}.get(scheme, scheme)
    return origin.lower().rstrip("/") == f"{web}://{host.lower()}"


@functools.cache
def local_names() -> frozenset[str]:
    """Names of this machine a browser may use: loopback names, the host name and its FQDN (looked up once)."""
    names = {"localhost", "127.0.0.1", "::1"}
    with contextlib.suppress(OSError):
        names.update({socket.gethostname().lower(), socket.getfqdn().lower()})
    return frozenset(n for n in names if n)


def host_allowed(host: str | None, bind_host: str, extra: tuple[str, ...] = ()) -> bool:
    """True if a ``Host`` header names this server.

    Loopback names, the address it listens on, the names in ``extra`` (``--allowed-host``) and,
    when it listens on every interface, any IP literal and the machine's own names. A DNS name
    that only resolves here (rebinding) is refused.
    """
    if not host:
        return False
    split = _split_host(host)
    if split is None or not split[0]:
        return False
    name = split[0]
    if name in local_names() or name == bind_host.lower() or name in (e.lower() for e in extra):
        return True
    if name.startswith("127."):
        with contextlib.suppress(ValueError):
            return ipaddress.ip_address(name).is_loopback
    if bind_host in ("0.0.0.0", "::", ""):
        with contextlib.suppress(ValueError):
            ipaddress.ip_address(name)
            return True
    return False


class DeviceKeys:
    """Signed device cookies: which accounts logged in from a browser before.

    The cookie holds up to `DEVICE_NAMES_MAX` ``name-digest.signature`` entries, each an HMAC
    of the account name under a key kept in ``<data_dir>/device.key`` (mode 0600).
    """

    def __init__(self, key: bytes):
        self._key = key

    @classmethod
    def in_dir(cls, data_dir: str | Path) -> DeviceKeys:
        """The key of a data directory, made on first use and whenever the file holds less than
        `DEVICE_KEY_BYTES` (a start on a full disk left it short: a short key would sign forgeable cookies).

        The key is written to a temporary file, synced and renamed, so a crash or a full disk never
        leaves a short ``device.key``; if it cannot be written, this run signs with a key kept in memory
        (device cookies then last until the server stops).
        """
        path = Path(data_dir) / "device.key"
        with contextlib.suppress(FileNotFoundError):
            key = path.read_bytes()
            if len(key) >= DEVICE_KEY_BYTES:
                return cls(key)
        key = secrets.token_bytes(DEVICE_KEY_BYTES)
        tmp = path.with_name(f".device.key.{os.getpid()}")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "wb") as f:
                f.write(key)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except OSError as exc:
            with contextlib.suppress(OSError):
                tmp.unlink()
            log.warning(f"{path} cannot be written ({exc}): device cookies last until this server stops")
        return cls(key)

    def _entry(self, name: str) -> str:
        tag = hashlib.sha256(name.lower().encode("utf-8", "backslashreplace")).digest()[:9]
        sig = hmac.new(self._key, tag, hashlib.sha256).digest()[:18]
        return base64.urlsafe_b64encode(tag).decode() + "." + base64.urlsafe_b64encode(sig).decode()

    def knows(self, cookie: str | None, name: str) -> bool:
        """True if ``cookie`` is a valid device cookie that logged in as ``name`` before."""
        if not cookie or len(cookie) > 64 * DEVICE_NAMES_MAX:
            return False
        want = self._entry(name)
        return any(hmac.compare_digest(e.encode(), want.encode()) for e in cookie.split("~"))

    def limit_key(self, name: str) -> str:
        """The login limiter's key of a known browser of ``name``: the account and its device entry, never
        the rest of the cookie (text appended to a stolen cookie must not open a fresh window)."""
        return f"device:{name.lower()}:{self._entry(name)}"

    def add(self, cookie: str | None, name: str) -> str:
        """The cookie value remembering ``name`` too (the oldest entry goes beyond the maximum)."""
        entry = self._entry(name)
        old = [e for e in (cookie or "").split("~") if e and e != entry and len(e) == len(entry)]
        return "~".join([*old[-(DEVICE_NAMES_MAX - 1):], entry])


class LoginLimiter:
    """Sliding-window limit on failed logins, per client address and per account name.

    Parameters
    ----------
    max_failures : int
        Failures allowed per key within ``window_s``.
    window_s : float
        Length of the window, s.
    """

    def __init__(self, max_failures: int = 5, window_s: float = 60.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.max_failures = max_failures
        self.window_s = window_s
        self._clock = clock
        self._fails: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def _recent(self, key: str, now: float) -> deque[float]:
        q = self._fails.setdefault(key, deque())
        while q and now - q[0] > self.window_s:
            q.popleft()
        return q

    def retry_after_s(self, *keys: str) -> float:
        """Seconds until another attempt is allowed for all ``keys`` (0 if allowed now)."""
        now = self._clock()
        wait = 0.0
        with self._lock:
            for key in keys:
                q = self._recent(key, now)
                if len(q) >= self.max_failures:
                    wait = max(wait, self.window_s - (now - q[0]))
                if not q:
                    self._fails.pop(key, None)
        return wait

    def failed(self, *keys: str) -> None:
        """Count one failed attempt against each key."""
        now = self._clock()
        with self._lock:
            if len(self._fails) > 10_000:  # bound memory under a flood of distinct names
                self._fails.clear()
            for key in keys:
                self._recent(key, now).append(now)

    def succeeded(self, *keys: str) -> None:
        """Forget the failures of these keys."""
        with self._lock:
            for key in keys:
                self._fails.pop(key, None)


class SetupToken:
    """The one-time token that creates the first admin while no account exists."""

    def __init__(self) -> None:
        self._token: str | None = None
        self._lock = threading.Lock()

    def issue(self) -> str:
        """Make (or return the existing) token."""
        with self._lock:
            if self._token is None:
                self._token = secrets.token_urlsafe(24)
            return self._token

    @property
    def active(self) -> bool:
        """True while a token is issued and unused."""
        return self._token is not None

    def consume(self, candidate: str) -> bool:
        """True, and the token is spent, if ``candidate`` is the token."""
        with self._lock:
            if self._token is None or not hmac.compare_digest(self._token.encode(), candidate.encode()):
                return False
            self._token = None
            return True

    def restore(self, token: str) -> None:
        """Put a consumed token back (the account it was spent on could not be created)."""
        with self._lock:
            self._token = token


def announce_setup(accounts: Accounts, setup: SetupToken, host: str, port: int) -> str | None:
    """While no account exists: issue the setup token and print its link on this console only.

    The token travels in the URL fragment, which browsers never send to the server, so it
    does not end up in access logs. Returns the link (None when accounts exist).
    """
    if accounts.user_count():
        return None
    shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
    if ":" in shown:
        shown = f"[{shown}]"
    link = f"http://{shown}:{port}/#setup={setup.issue()}"
    console("kneetune: no dashboard account exists yet. Open this one-time link to create the first admin\n"
            f"          (valid until used; or run `kneetune user add NAME --role admin`):\n          {link}")
    return link
