"""Dashboard accounts and login sessions in the store: unique names, roles, token digests, expiry."""

from __future__ import annotations

import pytest

from server.accounts import Accounts, UserExists
from sessions.store import Store


def test_users_unique_case_insensitive_and_first_admin_only_once():
    accounts = Accounts(Store(":memory:"))
    accounts.add_user("Anna", "admin", "h", only_if_none=True)
    with pytest.raises(UserExists):
        accounts.add_user("anna", "viewer", "h")
    with pytest.raises(UserExists):
        accounts.add_user("bert", "admin", "h", only_if_none=True)
    with pytest.raises(ValueError):
        accounts.add_user("carl", "root", "h")
    assert [u.name for u in accounts.users()] == ["Anna"]
    assert accounts.user_with_hash("ANNA")[0].role == "admin"


def test_login_session_stores_only_a_digest_and_dies_with_its_user():
    accounts = Accounts(Store(":memory:"))
    u = accounts.add_user("anna", "therapist", "h")
    accounts.add_login_session("secret-token", u.id, "csrf", ttl_s=60)
    assert accounts.login_session("secret-token").user.name == "anna"
    assert accounts.login_session("other") is None
    stored = accounts.store._db.execute("SELECT token_sha256 FROM login_sessions").fetchone()[0]
    assert "secret-token" not in stored and len(stored) == 64
    accounts.delete_user(u.id)
    assert accounts.login_session("secret-token") is None


def test_expired_session_is_invalid():
    accounts = Accounts(Store(":memory:"))
    u = accounts.add_user("anna", "therapist", "h")
    accounts.add_login_session("t", u.id, "c", ttl_s=-1)
    assert accounts.login_session("t") is None
