"""``/api/users``: accounts (admin only). Passwords go in, never out.

A new password or role set by an admin ends every session of that account (its open streams close
within 2 s), so the change holds at once; both are audited (the password as "changed", never its text).
"""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, Request, status
from pydantic import BaseModel, ConfigDict, Field

from .. import auth
from ..accounts import Accounts, User, UserExists
from ..deps import AccountsDep, AdminDep, StoreDep
from .auth import UserPublic

router = APIRouter(prefix="/api/users", tags=["users"])


class UserCreate(BaseModel):
    """A new account."""

    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")
    role: Literal["viewer", "therapist", "admin"]
    password: str = Field(min_length=auth.PASSWORD_MIN_CHARS, max_length=auth.PASSWORD_MAX_CHARS)


class RoleChange(BaseModel):
    """The role an account gets."""

    model_config = ConfigDict(extra="forbid")
    role: Literal["viewer", "therapist", "admin"]


class PasswordReset(BaseModel):
    """The new password an admin sets for an account."""

    model_config = ConfigDict(extra="forbid")
    password: str = Field(min_length=auth.PASSWORD_MIN_CHARS, max_length=auth.PASSWORD_MAX_CHARS)


def _account(accounts: Accounts, user_id: int) -> User:
    user = accounts.user_by_id(user_id) if 0 < user_id < 2**62 else None
    if user is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such account")
    return user


@router.get("", summary="all accounts")
def list_users(_: AdminDep, accounts: AccountsDep) -> list[UserPublic]:
    return [UserPublic.of(u) for u in accounts.users()]


@router.post("", status_code=status.HTTP_201_CREATED, summary="add an account",
             responses={409: {"description": "the name is taken"}})
def add_user(body: UserCreate, admin: AdminDep, store: StoreDep, accounts: AccountsDep) -> UserPublic:
    try:
        user = accounts.add_user(body.name, body.role, auth.hash_password(body.password))
    except UserExists as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    store.audit(admin.name, "user.add", None, {"name": user.name, "role": user.role}, applied=True)
    return UserPublic.of(user)


@router.delete("/{user_id}", summary="remove an account and end its sessions",
               responses={404: {"description": "no such account"}, 409: {"description": "that is you"}})
def delete_user(user_id: int, admin: AdminDep, store: StoreDep, accounts: AccountsDep) -> dict:
    if user_id == admin.id:
        raise HTTPException(status.HTTP_409_CONFLICT, "you cannot remove your own account")
    user = _account(accounts, user_id)
    accounts.delete_user(user_id)
    store.audit(admin.name, "user.delete", {"name": user.name, "role": user.role}, None, applied=True)
    return {"deleted": user.name}


@router.put("/{user_id}/role", summary="change an account's role and end its sessions",
            responses={404: {"description": "no such account"}, 409: {"description": "that is you"}})
def set_role(user_id: int, body: RoleChange, admin: AdminDep, store: StoreDep, accounts: AccountsDep) -> UserPublic:
    if user_id == admin.id:
        raise HTTPException(status.HTTP_409_CONFLICT, "you cannot change your own role: ask another admin")
    user = _account(accounts, user_id)
    if body.role != user.role:
        store.audit(admin.name, "user.role", {"name": user.name, "role": user.role},
                    {"name": user.name, "role": body.role}, applied=True)
        accounts.set_role(user_id, body.role)
        accounts.end_login_sessions(user_id)
    return UserPublic.of(_account(accounts, user_id))


@router.put("/{user_id}/password", summary="set an account's password and end its sessions",
            responses={404: {"description": "no such account"}})
def reset_password(user_id: int, body: PasswordReset, admin: AdminDep, store: StoreDep, accounts: AccountsDep,
                   request: Request) -> UserPublic:
    user = _account(accounts, user_id)
    store.audit(admin.name, "user.password", None, {"name": user.name, "password": "changed"}, applied=True)
    accounts.set_password_hash(user_id, auth.hash_password(body.password))
    accounts.end_login_sessions(user_id, request.cookies.get(auth.COOKIE_NAME) if user_id == admin.id else None)
    return UserPublic.of(_account(accounts, user_id))
