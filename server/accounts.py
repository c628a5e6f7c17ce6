"""Dashboard accounts and their browser sessions: the ``users`` and ``login_sessions`` tables of `sessions.store`.

`Accounts` wraps a `Store` and shares its connection and lock. A login session is kept under the
SHA-256 of its cookie token (`token_digest`), never the token itself, with its CSRF token; removing
an account ends its sessions (``ON DELETE CASCADE``). Changes to accounts are audited by the routes
that make them (`server.routes.auth`, `server.routes.users`), in the store's audit log.
"""

from __future__ import annotations

import hashlib
import sqlite3
import time
from dataclasses import dataclass

from controller.errors import KneetuneError
from sessions.store import Store, StoreError, inserted_id, rollback

ROLES = ("viewer", "therapist", "admin")

#: Languages of the browser UI (`web/messages.js`); "" follows the browser.
LANGUAGES = ("", "en", "de")


class UserExists(KneetuneError, ValueError):
    """An account of that name exists already; pick another name."""


@dataclass(frozen=True)
class User:
    """A dashboard account (without its hash)."""

    id: int
    name: str
    role: str
    created_at: float
    language: str = ""


@dataclass(frozen=True)
class LoginSession:
    """A live browser session: who, and the CSRF token its mutating requests must carry."""

    user: User
    csrf_token: str
    expires_at: float


def token_digest(token: str) -> str:
    """SHA-256 hex digest under which a session token is stored."""
    return hashlib.sha256(token.encode()).hexdigest()


class Accounts:
    """The dashboard accounts and login sessions of one store."""

    def __init__(self, store: Store):
        self.store = store
        self._db = store._db
        self._lock = store._lock

    # -- users ---------------------------------------------------------------------------
    @staticmethod
    def _user(row: sqlite3.Row) -> User:
        return User(id=row["id"], name=row["name"], role=row["role"], created_at=row["created_at"],
                    language=row["language"])

    def user_count(self) -> int:
        """Number of accounts."""
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM users").fetchone()[0])

    def add_user(self, name: str, role: str, password_hash: str, *, only_if_none: bool = False) -> User:
        """Create an account; with ``only_if_none`` only while no account exists (first admin).

        Raises `UserExists` if the name is taken (or, with ``only_if_none``, if any user exists).
        """
        if role not in ROLES:
            raise ValueError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
        with self._lock:
            try:
                self._db.execute("BEGIN IMMEDIATE")
                if only_if_none and self._db.execute("SELECT COUNT(*) FROM users").fetchone()[0]:
                    raise UserExists("an account exists already; log in instead")
                cur = self._db.execute(
                    "INSERT INTO users (name, role, password_hash, created_at) VALUES (?, ?, ?, ?)",
                    (name, role, password_hash, time.time()))
                self._db.execute("COMMIT")
            except sqlite3.IntegrityError:
                rollback(self._db)
                raise UserExists(f"an account named {name!r} exists already") from None
            except BaseException:
                rollback(self._db)
                raise
            user = self.user_by_id(inserted_id(cur))
        if user is None:
            raise StoreError(f"the account {name!r} was deleted as it was created")
        return user

    def user_by_id(self, user_id: int) -> User | None:
        """The account with this id, or None."""
        with self._lock:
            row = self._db.execute("SELECT * FROM users WHERE id = ?", (user_id,)).fetchone()
        return self._user(row) if row else None

    def user_with_hash(self, name: str) -> tuple[User, str] | None:
        """The account of this name (case-insensitive) and its password hash, or None."""
        with self._lock:
            row = self._db.execute("SELECT * FROM users WHERE name = ?", (name,)).fetchone()
        return (self._user(row), row["password_hash"]) if row else None

    def set_password_hash(self, user_id: int, password_hash: str) -> None:
        """Replace an account's hash (after argon2 asked for a rehash)."""
        with self._lock:
            self._db.execute("UPDATE users SET password_hash = ? WHERE id = ?", (password_hash, user_id))

    def set_role(self, user_id: int, role: str) -> None:
        """Change an account's role (one of `ROLES`)."""
        if role not in ROLES:
            raise ValueError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
        with self._lock:
            self._db.execute("UPDATE users SET role = ? WHERE id = ?", (role, user_id))

    def end_login_sessions(self, user_id: int, keep_token: str | None = None) -> int:
        """End every session of an account but the one of ``keep_token``; how many ended."""
        keep = token_digest(keep_token) if keep_token else ""
        with self._lock:
            return self._db.execute("DELETE FROM login_sessions WHERE user_id = ? AND token_sha256 != ?",
                                    (user_id, keep)).rowcount

    def set_language(self, user_id: int, language: str) -> None:
        """Set an account's UI language (one of `LANGUAGES`)."""
        if language not in LANGUAGES:
            raise ValueError(f"language must be one of {', '.join(LANGUAGES)}, got {language!r}")
        with self._lock:
            self._db.execute("UPDATE users SET language = ? WHERE id = ?", (language, user_id))

    def users(self) -> list[User]:
        """All accounts, by name."""
        with self._lock:
            rows = self._db.execute("SELECT * FROM users ORDER BY name").fetchall()
        return [self._user(r) for r in rows]

    def delete_user(self, user_id: int) -> bool:
        """Remove an account and its sessions; False if there was none."""
        with self._lock:
            return self._db.execute("DELETE FROM users WHERE id = ?", (user_id,)).rowcount > 0

    # -- login sessions ------------------------------------------------------------------
    def add_login_session(self, token: str, user_id: int, csrf_token: str, ttl_s: float) -> None:
        """Remember a new session under the digest of ``token`` for ``ttl_s`` seconds; drops expired sessions."""
        now = time.time()
        with self._lock:
            self._db.execute("DELETE FROM login_sessions WHERE expires_at < ?", (now,))
            self._db.execute(
                "INSERT INTO login_sessions (token_sha256, user_id, csrf_token, created_at, expires_at) "
                "VALUES (?, ?, ?, ?, ?)", (token_digest(token), user_id, csrf_token, now, now + ttl_s))

    def login_session(self, token: str) -> LoginSession | None:
        """The unexpired session of ``token``, or None."""
        with self._lock:
            row = self._db.execute(
                "SELECT s.csrf_token, s.expires_at, u.* FROM login_sessions s JOIN users u ON u.id = s.user_id "
                "WHERE s.token_sha256 = ? AND s.expires_at >= ?", (token_digest(token), time.time())).fetchone()
        if row is None:
            return None
        return LoginSession(user=self._user(row), csrf_token=row["csrf_token"], expires_at=row["expires_at"])

    def delete_login_session(self, token: str) -> None:
        """Forget a session (logout)."""
        with self._lock:
            self._db.execute("DELETE FROM login_sessions WHERE token_sha256 = ?", (token_digest(token),))
