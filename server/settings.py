"""The server's settings: one class, read from ``KNEETUNE_*`` environment variables."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from controller.paths import default_data_dir


class Settings(BaseSettings):
    """Configuration of the server process (the supervisor passes it through the environment)."""

    model_config = SettingsConfigDict(env_prefix="KNEETUNE_", extra="ignore")

    host: str = Field(default="127.0.0.1", description="address the dashboard listens on")
    port: int = Field(default=8000, ge=0, le=65535, description="dashboard port")
    viser_port: int = Field(default=8081, ge=0, le=65535, description="port of the 3D view")
    viser_host: str = Field(default="127.0.0.1", description="address the 3D view listens on; it has no login, "
                                                              "so loopback unless it should be seen on the network")
    view_3d: bool = Field(default=True, description="run the viser 3D leg view in this process")
    data_dir: Path = Field(default_factory=default_data_dir, description="sessions, recordings, accounts")
    shm_name: str | None = Field(default=None, description="controller segment; none: no controller")
    plant: Literal["sim", "hardware"] = Field(default="sim", description="what the controller drives")
    plant_detail: str = Field(default="", max_length=200, pattern=r"^[A-Za-z0-9_.:-]*$",
                              description="which one: 'patient:S1' (the virtual patient and its body), 'replay', "
                                          "'profile:NAME' (the hardware profile); stored with each session")
    status_window_s: float = Field(default=1.0, gt=0, le=30, description="window of the live loop statistics, s")
    view_file: Path | None = Field(default=None, description="where the server process writes the 3D view's "
                                                              "address (for the banner of `kneetune serve`)")
    gain_confirm_factor: float = Field(
        default=2.0, gt=1, le=100, description="the dashboard asks an explicit confirmation for a gain change by more "
                                               "than this factor (or its inverse) or to a bound")
    disk_warn_below_bytes: int = Field(
        default=2_000_000_000, ge=0, description="the dashboard warns when the data disk has less free, bytes "
                                                 "(2 GB: about 2.5 h of recording)")
    trial_min_bytes: int = Field(
        default=200_000_000, ge=0, description="no trial starts with less free on the data disk, bytes")
    max_body_bytes: int = Field(default=1_000_000, ge=1024, description="largest request body accepted, bytes")
    json_max_depth: int = Field(default=32, ge=4, le=1000, description="deepest JSON nesting accepted")
    allowed_hosts: tuple[str, ...] = Field(
        default=(), description="further names the dashboard is reached by (Host header), besides loopback, the "
                                "address it listens on and, on all interfaces, IP literals and this machine's names")
    forwarded_allow_ips: str = Field(
        default="", description="addresses of a reverse proxy whose X-Forwarded-For/-Proto are believed "
                                "(comma-separated); empty: none, the peer address is the client")
    tuning_seconds: float = Field(
        default=30.0, ge=2, le=300, description="walking time of each scored walk of a suggested-gains job started "
                                                "from the dashboard, s (the job's request may set its own)")
    tuning_seeds: int = Field(default=2, ge=1, le=20, description="seeds each candidate of such a job is scored on")
    tuning_heldout_seeds: int = Field(default=3, ge=1, le=20, description="seeds its start and proposal are "
                                                                          "re-scored on")
    tuning_heldout_seconds: float = Field(default=60.0, ge=2, le=300, description="walking time of each of those "
                                                                                  "re-scored walks, s")
    tuning_workers: int | None = Field(default=None, ge=1, le=512, description="evaluation processes of a "
                                                                           "suggested-gains job (none: the cores "
                                                                           "minus one for the controller)")
    tuning_ray_address: str | None = Field(default=None, max_length=300, description="run the jobs' walks on this "
                                                                                     "Ray cluster instead (needs "
                                                                                     "kneetune[cluster])")
    stall_threshold_s: float = Field(
        default=0.05, gt=0.002, le=10, description="a controller tick later than this after the previous one is a "
                                                   "stall: a safety event of the running trial, s")
    heartbeat_timeout_s: float = Field(
        default=0.5, gt=0, le=10, description="a controller whose last tick is older is reported not running, s")
