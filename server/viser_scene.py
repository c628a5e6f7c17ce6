"""The 3D body view: a viser 1.1.1 scene in a thread of the server process, shown by iframe.

The whole body in the sagittal plane (x walking direction, z up, a treadmill's frame: the
pelvis stays above the origin): trunk, pelvis and both legs (thigh, shank, foot), the
prosthetic side in its own colour, its knee sphere coloured by the commanded torque (blue
extension, grey none, red flexion), a marker under each heel and toe while it touches the
ground, and a label with gait state, knee angle and torque (and a fall) in symbols any reader
of the dashboard knows whatever its language ("3 · θ 41° · τ +12 Nm"; the dashboard beside it
names the state and keys the colours in the user's language). Every handle is made
once and only its pose, visibility or text is assigned afterwards, so the scene (replayed to
each new browser) does not grow over hours.

What the plant does not measure degrades the view, not the loop: the hardware has no trunk,
hip height, foot angles or ground contacts in its frame (NaN / -1 in the ring), so there the
trunk is hidden, the pelvis stands at `HIP_HEIGHT_M`, the feet are kept level and no contact
is shown: the two legs of the encoder and the IMUs. Segment lengths are those of a 1.80 m
adult whatever the subject: the view shows angles, not anthropometry.

Angles follow Winter: absolute segment angles counter-clockwise from +x, vertical = 90 deg,
knee = thigh - shank (flexion positive); the trunk runs hip to shoulders (upright 90), the
foot heel to toe (flat 0). A segment hanging down along -z (or standing up along +z) rotated
by phi = 90 - theta about +y points along theta; a foot along +x rotated by -theta; a child's
rotation is the difference.
"""

from __future__ import annotations

import contextlib
import json
import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlsplit

import numpy as np
import viser

from controller.law.frames import Contact
from controller.logs import logger

if TYPE_CHECKING:
    from fastapi import FastAPI
    from viser.infra import WebsockClientConnection

    from .settings import Settings
    from .telemetry import Telemetry

#: Segment lengths, m (a 1.80 m adult, Winter's anthropometric ratios).
THIGH_M = 0.44
SHANK_M = 0.44
HIP_HEIGHT_M = 0.92
HIP_HALF_WIDTH_M = 0.10
TRUNK_M = 0.50
#: Heel and toe of a foot in its ankle frame (x forward along the foot, z up), m.
HEEL_X_M, TOE_X_M, SOLE_Z_M = -0.05, 0.19, -0.07
#: Torque at which the knee sphere is fully coloured, Nm.
TORQUE_FULL_NM = 40.0
UPDATE_HZ = 30.0
_SOUND = (196, 178, 160)
_PROSTHETIC = (70, 110, 150)
_PELVIS = (150, 150, 158)
_CONTACT = (60, 170, 90)

log = logger("server")


def _ry(phi_rad: float) -> tuple[float, float, float, float]:
    return (math.cos(phi_rad / 2), 0.0, math.sin(phi_rad / 2), 0.0)


def torque_colour(tau_nm: float) -> tuple[int, int, int]:
    """RGB of the knee sphere: grey at 0, toward red (flexion) or blue (extension) with |tau|."""
    if not math.isfinite(tau_nm):
        return (120, 120, 120)
    a = min(1.0, abs(tau_nm) / TORQUE_FULL_NM)
    target = (215, 48, 39) if tau_nm > 0 else (49, 110, 200)
    base = (170, 170, 170)
    red, green, blue = (round(b + (t - b) * a) for b, t in zip(base, target, strict=True))
    return red, green, blue


def leg_rotations(thigh_deg: float, knee_deg: float, foot_deg: float = math.nan) -> tuple[tuple, tuple, tuple]:
    """Hip, knee and ankle frame rotations (wxyz, each relative to its parent) of one leg.

    The hip rotation is absolute (the pelvis frame is unrotated); the foot takes its absolute
    angle ``foot_deg`` (heel to toe, flat 0, toe up > 0), or is kept level when that is NaN.
    """
    if not (math.isfinite(thigh_deg) and math.isfinite(knee_deg)):
        thigh_deg, knee_deg = 90.0, 0.0
    phi_thigh = math.radians(90.0 - thigh_deg)
    phi_knee = math.radians(knee_deg)
    phi_foot = -math.radians(foot_deg) if math.isfinite(foot_deg) else 0.0
    phi_ankle = phi_foot - (phi_thigh + phi_knee)
    return _ry(phi_thigh), _ry(phi_knee), _ry(phi_ankle)


def trunk_rotation(trunk_deg: float) -> tuple[float, float, float, float]:
    """Rotation (wxyz) of the trunk frame on the pelvis: its +z runs hip to shoulders at ``trunk_deg``."""
    return _ry(math.radians(90.0 - trunk_deg)) if math.isfinite(trunk_deg) else _ry(0.0)


class _Leg:
    def __init__(self, scene: viser.SceneApi, side: str, y: float, colour: tuple[int, int, int],
                 prosthetic: bool) -> None:
        root = f"/body/pelvis/{side}"
        self.hip = scene.add_frame(root, show_axes=False, position=(0.0, y, 0.0))
        scene.add_box(f"{root}/thigh", color=colour, dimensions=(0.10, 0.10, THIGH_M - 0.06),
                      position=(0, 0, -THIGH_M / 2))
        self.knee = scene.add_frame(f"{root}/knee", show_axes=False, position=(0, 0, -THIGH_M))
        self.joint = scene.add_icosphere(f"{root}/knee/joint", radius=0.06 if prosthetic else 0.045,
                                         color=(170, 170, 170) if prosthetic else colour)
        scene.add_cylinder(f"{root}/knee/shank", radius=0.035 if prosthetic else 0.045,
                           height=SHANK_M - 0.05, color=colour, position=(0, 0, -SHANK_M / 2))
        self.ankle = scene.add_frame(f"{root}/knee/ankle", show_axes=False, position=(0, 0, -SHANK_M))
        scene.add_box(f"{root}/knee/ankle/foot", color=colour, dimensions=(0.25, 0.09, 0.06),
                      position=(0.07, 0, -0.04))
        self.heel = scene.add_icosphere(f"{root}/knee/ankle/heel_contact", radius=0.025, color=_CONTACT,
                                        position=(HEEL_X_M, 0, SOLE_Z_M), visible=False)
        self.toe = scene.add_icosphere(f"{root}/knee/ankle/toe_contact", radius=0.025, color=_CONTACT,
                                       position=(TOE_X_M, 0, SOLE_Z_M), visible=False)

    def set(self, thigh_deg: float, knee_deg: float, foot_deg: float = math.nan,
            heel: bool = False, toe: bool = False) -> None:
        self.hip.wxyz, self.knee.wxyz, self.ankle.wxyz = leg_rotations(thigh_deg, knee_deg, foot_deg)
        if self.heel.visible != heel:
            self.heel.visible = heel
        if self.toe.visible != toe:
            self.toe.visible = toe


class LegScene:
    """The viser server and its body scene.

    Parameters
    ----------
    host : str
        Address to bind (the dashboard's own; default loopback).
    port : int
        Wanted port; viser moves up if it is taken, so read `port` afterwards.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8081) -> None:
        self.server = viser.ViserServer(host=host, port=port, label="kneetune 3D view", verbose=False)
        self.server.gui.configure_theme(show_logo=False, show_share_button=False, control_layout="floating",
                                        control_width="small", brand_color=(70, 110, 150))
        self.server.gui.set_panel_label("kneetune")
        scene = self.server.scene
        scene.set_up_direction("+z")
        scene.add_grid("/ground", width=4.0, height=2.0, cell_size=0.25, position=(0.0, 0.0, 0.0))
        self.pelvis = scene.add_frame("/body/pelvis", show_axes=False, position=(0.0, 0.0, HIP_HEIGHT_M))
        scene.add_box("/body/pelvis/box", color=_PELVIS, dimensions=(0.18, 2 * HIP_HALF_WIDTH_M + 0.12, 0.12),
                      position=(0, 0, 0.04))
        self.trunk = scene.add_frame("/body/pelvis/trunk", show_axes=False, visible=False)
        scene.add_box("/body/pelvis/trunk/box", color=_PELVIS, dimensions=(0.16, 2 * HIP_HALF_WIDTH_M + 0.10, TRUNK_M),
                      position=(0, 0, 0.10 + TRUNK_M / 2))
        scene.add_icosphere("/body/pelvis/trunk/head", radius=0.10, color=_PELVIS, position=(0, 0, 0.22 + TRUNK_M))
        # Prosthetic side nearest the camera (camera on -y).
        self.prosthetic = _Leg(scene, "prosthetic", -HIP_HALF_WIDTH_M, _PROSTHETIC, prosthetic=True)
        self.sound = _Leg(scene, "sound", HIP_HALF_WIDTH_M, _SOUND, prosthetic=False)
        self._label_text = "…"
        self.label = scene.add_label("/body/pelvis/label", self._label_text, position=(-0.15, -0.3, 0.3),
                                     anchor="bottom-center", font_size_mode="screen", font_screen_scale=1.8)
        # 38 deg vertical field from 3.6 m at the body's mid-height: -0.4 .. 2.1 m in view, head to heel
        self.server.initial_camera.fov = math.radians(38.0)
        self.server.initial_camera.position = (0.6, -3.6, 1.05)
        self.server.initial_camera.look_at = (0.1, 0.0, 0.85)
        # Some panel content, so that the panel shows a legend rather than the connection settings; the
        # dashboard keys the colours in the user's language, this one serves the view opened on its own.
        self.server.gui.add_markdown("Blue: prosthesis · knee red/blue: flexion/extension torque · green dots: "
                                     "heel/toe on the ground\n\nBlau: Prothese · Knie rot/blau: Beuge-/Streckmoment · "
                                     "grüne Punkte: Ferse/Zehen am Boden")
        # docked, the panel insets the canvas instead of floating over the body; minimised to its rail,
        # the legs keep the room, and one click opens the legend
        self.server.gui.main_panel.dock_right()
        self.server.gui.main_panel.minimize()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.updates = 0

    @property
    def port(self) -> int:
        """The port viser actually listens on."""
        return self.server.get_port()

    def node_count(self) -> int:
        """Scene nodes that exist (constant after construction)."""
        return len(self.server.scene._handle_from_node_name)

    def show(self, thigh_deg: float, knee_deg: float, sound_thigh_deg: float, sound_shank_deg: float,
             gait_state: int, torque_nm: float, hip_height_m: float = math.nan, trunk_deg: float = math.nan,
             foot_deg: float = math.nan, sound_foot_deg: float = math.nan, contacts: int = -1,
             fallen: bool = False) -> None:
        """Pose the body, colour the knee by torque, and write the label of the same tick (sent when it changes).

        The whole-body arguments (deg, m; ``contacts``: `controller.law.frames.Contact` bits) are
        optional: NaN / -1 (not measured) hides the trunk and the contacts, keeps a foot level
        and the pelvis at `HIP_HEIGHT_M`.
        """
        c = contacts if contacts >= 0 else 0
        with self.server.atomic():
            z = hip_height_m if math.isfinite(hip_height_m) else HIP_HEIGHT_M
            self.pelvis.position = (0.0, 0.0, z)
            has_trunk = math.isfinite(trunk_deg)
            if self.trunk.visible != has_trunk:
                self.trunk.visible = has_trunk
            if has_trunk:
                self.trunk.wxyz = trunk_rotation(trunk_deg)
            self.prosthetic.set(thigh_deg, knee_deg, foot_deg, bool(c & Contact.PROSTHETIC_HEEL),
                                bool(c & Contact.PROSTHETIC_TOE))
            self.sound.set(sound_thigh_deg, sound_thigh_deg - sound_shank_deg, sound_foot_deg,
                           bool(c & Contact.SOUND_HEEL), bool(c & Contact.SOUND_TOE))
            self.prosthetic.joint.color = torque_colour(torque_nm)
            # in the same message as the pose: a label a frame behind the body says "θ 41°" over a straight knee
            knee = f"{knee_deg:.0f}°" if math.isfinite(knee_deg) else "–"
            tau = f"{torque_nm:+.0f} Nm" if math.isfinite(torque_nm) else "–"
            state = f"{gait_state}" if 1 <= gait_state <= 4 else "–"
            text = f"{'⚠ ' if fallen else ''}{state} · θ {knee} · τ {tau}"
            if text != self._label_text:
                self._label_text = text
                self.label.text = text
        self.updates += 1

    def show_record(self, r: np.void) -> None:
        """`show` one telemetry ring record (`controller.runtime.ipc.RECORD_DTYPE`)."""
        self.show(float(r["thigh_angle_deg"]), float(r["knee_angle_deg"]), float(r["sound_thigh_angle_deg"]),
                  float(r["sound_shank_angle_deg"]), int(r["gait_state"]), float(r["knee_torque_nm"]),
                  float(r["hip_height_m"]), float(r["trunk_angle_deg"]), float(r["foot_angle_deg"]),
                  float(r["sound_foot_angle_deg"]), int(r["contacts"]), bool(r["fallen"]))

    def follow(self, telemetry: Telemetry) -> None:
        """Animate from the controller's ring at `UPDATE_HZ` in a daemon thread (latest tick only)."""
        def run() -> None:
            reader = None
            period = 1.0 / UPDATE_HZ
            while not self._stop.wait(period):
                try:
                    if reader is None:
                        reader = telemetry.reader("latest")
                    rec = reader.latest(1)
                    if rec.size:
                        self.show_record(rec[-1])
                except Exception:  # no controller yet, or it restarted: try again later
                    reader = None
                    self._stop.wait(0.5)

        self._thread = threading.Thread(target=run, name="viser-follow", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop following and shut viser down (frees its port)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.server.stop()



def guard(server: viser.ViserServer, origin_ok: Callable[[str | None, str | None], bool]) -> None:
    """Refuse websocket clients whose ``Origin``/``Host`` ``origin_ok(origin, host)`` rejects, and
    never open a share tunnel (viser 1.1.1 acts on a client's share request, button hidden or not).

    The check runs first among the connection callbacks, before the scene is replayed to the
    client, so a foreign page gets no pose, gait state or torque.
    """
    from viser import _messages as viser_messages

    ws = server._websock_server

    async def check(conn: WebsockClientConnection) -> None:
        live = ws._live_connections.get(conn.client_id)
        request = None if live is None else live.request
        if live is not None and (request is None
                                 or not origin_ok(request.headers.get("Origin"), request.headers.get("Host"))):
            await live.close(1008, "foreign origin")

    ws._client_connect_cb.insert(0, check)
    if viser_messages.ShareUrlRequest in ws._incoming_handlers:
        ws.unregister_handler(viser_messages.ShareUrlRequest)
    server.request_share_url = lambda *args, **kwargs: None  # type: ignore[method-assign]  # patches viser


def start_for(app: FastAPI) -> LegScene | None:
    """Start the 3D view for a server app (``settings.view_3d``), following its telemetry.

    Sets ``app.state.leg_scene``; returns None, leaving the dashboard without a 3D view, if
    viser cannot start (the reason is printed).
    """
    settings = app.state.settings
    if not settings.view_3d:
        return None
    try:
        scene = LegScene(settings.viser_host, settings.viser_port)
    except OSError as exc:
        log.warning(f"the 3D view could not start ({exc}); the dashboard runs without it")
        return None
    guard(scene.server, lambda origin, host: _viser_origin_ok(settings, scene.port, origin, host))
    scene.follow(app.state.telemetry)
    app.state.leg_scene = scene
    return scene


def write_view_file(settings: Settings, scene: LegScene | None) -> None:
    """Write where the 3D view listens (``{"host", "port"}``, port None without a view) to
    ``settings.view_file``, for the banner of `kneetune serve`; nothing if unset or unwritable."""
    path = settings.view_file
    if path is None:
        return
    with contextlib.suppress(OSError):
        Path(path).write_text(json.dumps({"host": settings.viser_host,
                                          "port": None if scene is None else scene.port}))


def _viser_origin_ok(settings: Settings, viser_port: int, origin: str | None, host: str | None) -> bool:
    # The 3D view's own page (its port) or the dashboard (its port), on a host this server serves.
    from .auth import host_allowed

    bind = settings.viser_host
    extra = tuple(settings.allowed_hosts)
    if not host_allowed(host, bind, extra):
        return False
    if origin is None:
        return True   # not a browser (a browser always sends Origin on a websocket)
    try:
        o = urlsplit(origin)
        port = o.port or {"http": 80, "https": 443}.get(o.scheme)
    except ValueError:
        return False
    return o.scheme in ("http", "https") and port in (viser_port, settings.port) \
        and (host_allowed(o.netloc, bind, extra) or host_allowed(o.netloc, settings.host, extra))
