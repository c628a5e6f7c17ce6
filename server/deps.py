"""Dependencies of the routes, as ``Annotated`` aliases (override them in tests).

Route signatures read as a list of what a handler needs::

    def put_gains(user: TherapistDep, ctl: ControllerDep, store: StoreDep): ...

Everything long-lived hangs off ``app.state``: ``settings``, ``telemetry`` (the controller
segment: ring, config, mailbox), and the dashboard's ``store`` (`sessions.store.Store`; its
clinical tables through `ClinicDep`, its accounts and login sessions through `AccountsDep`),
``limiter`` (`server.auth.LoginLimiter`), ``devices`` (`server.auth.DeviceKeys`), ``setup_token``
(`server.auth.SetupToken`), ``command_lock`` and ``tuning_runner`` (`server.tuning_runner.TuningRunner`;
its jobs through `TuningJobsDep`) (set by `attach_state`).

Access rules, applied here once: no valid session cookie -> 401; a mutating method without
the session's CSRF token or from a foreign Origin -> 403; a role below the route's -> 403.
"""

from __future__ import annotations

import secrets
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Protocol

from fastapi import Depends, FastAPI, HTTPException, Request, status

from controller.runtime.ipc import Reply
from sessions.clinic import Clinic
from sessions.store import Store
from sessions.tuning import TuningJobs

from . import auth
from .accounts import Accounts, LoginSession, User
from .settings import Settings
from .telemetry import Telemetry
from .tuning_runner import TuningRunner

_SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


class ControllerLink(Protocol):
    """What the routes need of the controller (`server.telemetry.Telemetry` is one)."""

    def config(self) -> dict[str, Any] | None:
        """``{"config": ControllerConfig JSON, "estop": bool, ...}``, None before the controller published one."""

    def send(self, command: dict[str, Any], timeout_s: float = 1.0) -> Reply:
        """Send one mailbox command (`controller.runtime.commands.COMMANDS`) and wait for the reply."""


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_telemetry(request: Request) -> Telemetry:
    return request.app.state.telemetry


def get_store(request: Request) -> Store:
    """The session store."""
    return request.app.state.store


def get_limiter(request: Request) -> auth.LoginLimiter:
    """The login rate limiter."""
    return request.app.state.limiter


def get_devices(request: Request) -> auth.DeviceKeys:
    """The key of the device cookies (browsers that logged in before)."""
    return request.app.state.devices


def get_setup_token(request: Request) -> auth.SetupToken:
    """The first-admin setup token."""
    return request.app.state.setup_token


def get_command_lock(request: Request) -> threading.Lock:
    """Serialises read-check-send of configuration changes (version checks stay exact)."""
    return request.app.state.command_lock


SettingsDep = Annotated[Settings, Depends(get_settings)]
TelemetryDep = Annotated[Telemetry, Depends(get_telemetry)]
#: The controller as the tuning routes see it: the same object as TelemetryDep, one override.
ControllerDep = Annotated[ControllerLink, Depends(get_telemetry)]
StoreDep = Annotated[Store, Depends(get_store)]
LimiterDep = Annotated[auth.LoginLimiter, Depends(get_limiter)]
DevicesDep = Annotated[auth.DeviceKeys, Depends(get_devices)]
SetupTokenDep = Annotated[auth.SetupToken, Depends(get_setup_token)]
CommandLockDep = Annotated[threading.Lock, Depends(get_command_lock)]


def get_clinic(store: StoreDep) -> Clinic:
    """The clinic's data in the app's store."""
    return Clinic(store)


def get_accounts(store: StoreDep) -> Accounts:
    """The dashboard accounts and login sessions of the app's store."""
    return Accounts(store)


def get_data_dir(settings: SettingsDep) -> Path:
    """The data directory (recordings, custom protocols and instruments)."""
    return Path(settings.data_dir)


def get_tuning_jobs(store: StoreDep) -> TuningJobs:
    """The suggested-gains jobs of the app's store."""
    return TuningJobs(store)


def get_tuning_runner(request: Request) -> TuningRunner:
    """The child processes of the suggested-gains jobs."""
    return request.app.state.tuning_runner


ClinicDep = Annotated[Clinic, Depends(get_clinic)]
AccountsDep = Annotated[Accounts, Depends(get_accounts)]
DataDirDep = Annotated[Path, Depends(get_data_dir)]
TuningJobsDep = Annotated[TuningJobs, Depends(get_tuning_jobs)]
TuningRunnerDep = Annotated[TuningRunner, Depends(get_tuning_runner)]


def get_login_session(request: Request, accounts: AccountsDep) -> LoginSession:
    """The caller's session: 401 without one; 403 for a mutating request failing the CSRF checks."""
    session = auth.session_of(accounts, request.cookies.get(auth.COOKIE_NAME))
    if session is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "log in first")
    if request.method not in _SAFE_METHODS:
        if not auth.origin_ok(request.headers.get("origin"), request.headers.get("host"), request.url.scheme):
            raise HTTPException(status.HTTP_403_FORBIDDEN, "request from a foreign origin refused")
        if not auth.csrf_ok(session, request.headers.get(auth.CSRF_HEADER)):
            raise HTTPException(status.HTTP_403_FORBIDDEN,
                                f"missing or wrong {auth.CSRF_HEADER} header: reload the page")
    return session


#: The caller's login (an account's browser session; not a clinical `sessions.models.Session`).
LoginDep = Annotated[LoginSession, Depends(get_login_session)]


def _needs(role: str) -> Callable[[LoginSession], User]:
    def dependency(login: LoginDep) -> User:
        if not auth.role_allows(login.user.role, role):
            raise HTTPException(status.HTTP_403_FORBIDDEN, f"this needs the {role} role")
        return login.user
    dependency.__name__ = f"needs_{role}"
    return dependency


ViewerDep = Annotated[User, Depends(_needs("viewer"))]
TherapistDep = Annotated[User, Depends(_needs("therapist"))]
AdminDep = Annotated[User, Depends(_needs("admin"))]


def attach_state(app: FastAPI, store: Store, limiter: auth.LoginLimiter | None = None) -> None:
    """Put the dashboard's long-lived objects on ``app.state`` (call once, at start-up)."""
    app.state.store = store
    app.state.limiter = limiter or auth.LoginLimiter()
    app.state.setup_token = auth.SetupToken()
    app.state.command_lock = threading.Lock()
    app.state.tuning_runner = TuningRunner()
    app.state.devices = (auth.DeviceKeys(secrets.token_bytes(32)) if store.path == ":memory:"
                         else auth.DeviceKeys.in_dir(Path(store.path).parent))
