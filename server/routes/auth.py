"""``/api/auth``: log in and out, who am I, and the one-time creation of the first admin."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, HTTPException, Request, Response, status
from pydantic import BaseModel, ConfigDict, Field

from .. import auth
from ..accounts import Accounts, User, UserExists
from ..deps import AccountsDep, DevicesDep, LimiterDep, LoginDep, SetupTokenDep, StoreDep

router = APIRouter(prefix="/api/auth", tags=["auth"])

#: Lifetime of a browser session, s (a clinic day).
SESSION_TTL_S = 12 * 3600.0
#: Lifetime of the device cookie that admits a known browser past the account's failure window, s.
DEVICE_TTL_S = 400 * 86400.0


class Credentials(BaseModel):
    """Name and password."""

    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=auth.PASSWORD_MAX_CHARS)


class SetupRequest(Credentials):
    """The setup token from the server console and the first admin's credentials."""

    token: str = Field(min_length=1, max_length=128)


class UserPublic(BaseModel):
    """An account as the browser sees it."""

    id: int
    name: str
    role: str
    language: str = Field(default="", description="the account's UI language: en, de, or empty: the browser's")

    @classmethod
    def of(cls, user: User) -> UserPublic:
        """From a store record."""
        return cls(id=user.id, name=user.name, role=user.role, language=user.language)


class LanguageChoice(BaseModel):
    """The UI language of the logged-in account."""

    model_config = ConfigDict(extra="forbid")
    language: Literal["", "en", "de"]


class Me(BaseModel):
    """The logged-in user and the CSRF token their mutating requests must send as X-CSRF-Token."""

    user: UserPublic
    csrf_token: str


class SetupState(BaseModel):
    """Whether the dashboard still waits for its first admin."""

    needed: bool


def _start_session(response: Response, request: Request, accounts: Accounts, user: User) -> Me:
    token, csrf = auth.open_session(accounts, user, SESSION_TTL_S)
    response.set_cookie(auth.COOKIE_NAME, token, max_age=int(SESSION_TTL_S), path="/", httponly=True,
                        samesite="strict", secure=request.url.scheme == "https")
    return Me(user=UserPublic.of(user), csrf_token=csrf)


def _check_origin(request: Request) -> None:
    if not auth.origin_ok(request.headers.get("origin"), request.headers.get("host"), request.url.scheme):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "request from a foreign origin refused")


@router.post("/login", summary="log in; sets the session cookie",
             responses={401: {"description": "wrong name or password"},
                        429: {"description": "too many failed attempts"}})
def login(body: Credentials, request: Request, response: Response, accounts: AccountsDep,
          limiter: LimiterDep, devices: DevicesDep) -> Me:
    """Failures count per address and per account for unknown browsers; a browser this account
    logged in from before (device cookie) is counted on its own, so strangers cannot lock it out."""
    _check_origin(request)
    cookie = request.cookies.get(auth.DEVICE_COOKIE)
    name = body.username.lower()
    if devices.knows(cookie, name):
        keys: tuple[str, ...] = (devices.limit_key(name),)
    else:
        keys = (f"ip:{request.client.host if request.client else '?'}", f"user:{name}")
    wait = limiter.retry_after_s(*keys)
    if wait > 0:
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                            f"too many failed logins: try again in {int(wait) + 1} s (from a browser that logged "
                            "in to this account before, the right password is still admitted)",
                            headers={"Retry-After": str(int(wait) + 1)})
    user = auth.authenticate(accounts, body.username, body.password)
    if user is None:
        limiter.failed(*keys)
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong name or password")
    limiter.succeeded(*keys)
    me = _start_session(response, request, accounts, user)
    response.set_cookie(auth.DEVICE_COOKIE, devices.add(cookie, name), max_age=int(DEVICE_TTL_S),
                        path="/api/auth", httponly=True, samesite="strict", secure=request.url.scheme == "https")
    return me


@router.post("/logout", summary="end this session")
def logout(login: LoginDep, request: Request, response: Response, accounts: AccountsDep) -> dict:
    accounts.delete_login_session(request.cookies.get(auth.COOKIE_NAME, ""))
    response.delete_cookie(auth.COOKIE_NAME, path="/", httponly=True, samesite="strict")
    return {"logged_out": login.user.name}


@router.get("/me", summary="the logged-in user and the CSRF token")
def me(login: LoginDep) -> Me:
    return Me(user=UserPublic.of(login.user), csrf_token=login.csrf_token)


class PasswordChange(BaseModel):
    """The logged-in account's current password and its new one."""

    model_config = ConfigDict(extra="forbid")
    current_password: str = Field(min_length=1, max_length=auth.PASSWORD_MAX_CHARS)
    new_password: str = Field(min_length=auth.PASSWORD_MIN_CHARS, max_length=auth.PASSWORD_MAX_CHARS)


@router.put("/me/password", summary="change the logged-in account's password; its other sessions end",
            responses={403: {"description": "the current password is wrong"}, 429: {"description": "too many"}})
def change_password(body: PasswordChange, login: LoginDep, request: Request, store: StoreDep,
                    accounts: AccountsDep, limiter: LimiterDep) -> Me:
    """The current password is checked (its failures count against the account's login window), the new one
    stored, every other session of the account ended (this one stays) and the change audited."""
    key = f"user:{login.user.name.lower()}"
    wait = limiter.retry_after_s(key)
    if wait > 0:
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS, f"too many wrong passwords: try again in "
                            f"{int(wait) + 1} s", headers={"Retry-After": str(int(wait) + 1)})
    if auth.authenticate(accounts, login.user.name, body.current_password) is None:
        limiter.failed(key)
        raise HTTPException(status.HTTP_403_FORBIDDEN, "the current password is wrong: nothing was changed")
    store.audit(login.user.name, "user.password", None, {"name": login.user.name, "password": "changed"},
                applied=True)
    accounts.set_password_hash(login.user.id, auth.hash_password(body.new_password))
    accounts.end_login_sessions(login.user.id, request.cookies.get(auth.COOKIE_NAME))
    return Me(user=UserPublic.of(login.user), csrf_token=login.csrf_token)


@router.put("/me/language", summary="set the logged-in account's UI language")
def set_language(body: LanguageChoice, login: LoginDep, accounts: AccountsDep) -> Me:
    accounts.set_language(login.user.id, body.language)
    user = accounts.user_by_id(login.user.id)
    if user is None:   # the account was removed meanwhile
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "log in first")
    return Me(user=UserPublic.of(user), csrf_token=login.csrf_token)


@router.get("/setup", summary="whether the first admin still has to be created")
def setup_state(accounts: AccountsDep) -> SetupState:
    return SetupState(needed=accounts.user_count() == 0)


@router.post("/setup", status_code=status.HTTP_201_CREATED, summary="create the first admin with the setup token",
             responses={403: {"description": "wrong or used setup token"},
                        409: {"description": "an account exists already"}})
def setup(body: SetupRequest, request: Request, response: Response, store: StoreDep, accounts: AccountsDep,
          token: SetupTokenDep, limiter: LimiterDep) -> Me:
    _check_origin(request)
    if accounts.user_count():
        raise HTTPException(status.HTTP_409_CONFLICT, "the dashboard is set up already: log in")
    key = f"setup:{request.client.host if request.client else '?'}"
    if limiter.retry_after_s(key) > 0:
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS, "too many wrong setup tokens: wait a minute")
    problem = auth.check_password_rules(body.password)
    if problem:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                            {"message": problem, "problems": [{"field": "password", "value": None,
                                                               "bound": f">= {auth.PASSWORD_MIN_CHARS} characters",
                                                               "message": problem}]})
    if not token.consume(body.token):
        limiter.failed(key)
        raise HTTPException(status.HTTP_403_FORBIDDEN,
                            "wrong or used setup token: use the link printed by `kneetune serve`")
    try:
        user = accounts.add_user(body.username, "admin", auth.hash_password(body.password), only_if_none=True)
    except UserExists as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    except BaseException:
        token.restore(body.token)
        raise
    store.audit(user.name, "user.add", None, {"name": user.name, "role": user.role}, applied=True,
                reason="first admin, created with the setup link")
    return _start_session(response, request, accounts, user)
