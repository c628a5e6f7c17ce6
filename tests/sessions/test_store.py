"""The session store: schema migrations, the append-only audit log."""

from __future__ import annotations

import sqlite3

import pytest

from sessions import store as store_mod
from sessions.store import MIGRATIONS, Store, StoreError, open_store


def test_new_file_is_migrated_wal_and_foreign_keys(tmp_path):
    s = open_store(tmp_path / "d")
    assert s.schema_version() == len(MIGRATIONS)
    assert s._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert s._db.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    s.close()
    again = open_store(tmp_path / "d")  # reopening runs nothing twice
    assert again.schema_version() == len(MIGRATIONS)


def test_newer_schema_is_refused(tmp_path):
    path = tmp_path / "x.sqlite3"
    Store(path).close()
    db = sqlite3.connect(path)
    db.execute(f"PRAGMA user_version = {len(MIGRATIONS) + 1}")
    db.close()
    with pytest.raises(StoreError, match="newer"):
        Store(path)


def test_a_later_migration_runs_on_an_old_file(tmp_path, monkeypatch):
    path = tmp_path / "x.sqlite3"
    Store(path).close()
    monkeypatch.setattr(store_mod, "MIGRATIONS", (*MIGRATIONS, "CREATE TABLE later_step (id INTEGER PRIMARY KEY);"))
    s = Store(path)
    assert s.schema_version() == len(MIGRATIONS) + 1
    s._db.execute("INSERT INTO later_step (id) VALUES (1)")


def test_audit_is_append_only_and_newest_first():
    s = Store(":memory:")
    s.audit("anna", "gains", {"K": 1}, {"K": 2}, applied=True, reason="stiffer")
    s.audit("anna", "humrac", False, True, applied=False, detail="refused")
    entries = s.audit_entries()
    assert [e.action for e in entries] == ["humrac", "gains"]
    assert entries[1].old == {"K": 1} and entries[1].new == {"K": 2} and entries[1].applied
    assert [e.action for e in s.audit_entries(action="gains")] == ["gains"]
    assert [e.action for e in s.audit_entries(before_id=entries[0].id)] == ["gains"]
    with pytest.raises(sqlite3.IntegrityError, match="append-only"):
        s._db.execute("UPDATE audit SET applied = 0")
    with pytest.raises(sqlite3.IntegrityError, match="append-only"):
        s._db.execute("DELETE FROM audit")
