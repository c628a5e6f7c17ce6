"""The 3D view: leg kinematics, torque colour, handles reused (no growth), ``/api/view`` URL from viser's port."""

from __future__ import annotations

import math

import numpy as np
import pytest
import viser.transforms as tf
from fastapi.testclient import TestClient

from server import viser_scene
from server.viser_scene import LegScene, leg_rotations, torque_colour
from sessions.store import Store
from tests.support.fakes import FakeController, add_users, login, make_app
from tests.support.serve import free_port


def _down(wxyz) -> np.ndarray:
    return tf.SO3(np.asarray(wxyz)).apply(np.array([0.0, 0.0, -1.0]))


def test_segments_point_along_winter_angles():
    hip, knee, ankle = leg_rotations(thigh_deg=110.0, knee_deg=30.0)
    thigh_dir = _down(hip)
    assert thigh_dir[0] == pytest.approx(-math.cos(math.radians(110)))  # forward: hip flexed
    assert thigh_dir[2] == pytest.approx(-math.sin(math.radians(110)))
    shank = tf.SO3(np.asarray(hip)) @ tf.SO3(np.asarray(knee))
    shank_deg = 110.0 - 30.0  # knee = thigh - shank
    assert shank.apply(np.array([0, 0, -1.0]))[0] == pytest.approx(-math.cos(math.radians(shank_deg)))
    foot = shank @ tf.SO3(np.asarray(ankle))
    assert foot.apply(np.array([1.0, 0, 0])) == pytest.approx([1, 0, 0], abs=1e-9)  # kept level
    assert leg_rotations(math.nan, 10) == leg_rotations(90, 0)


def test_a_measured_foot_and_trunk_take_their_absolute_angles():
    hip, knee, ankle = leg_rotations(thigh_deg=100.0, knee_deg=20.0, foot_deg=15.0)   # toe up 15 deg
    foot = tf.SO3(np.asarray(hip)) @ tf.SO3(np.asarray(knee)) @ tf.SO3(np.asarray(ankle))
    toe = foot.apply(np.array([1.0, 0, 0]))
    assert math.degrees(math.atan2(toe[2], toe[0])) == pytest.approx(15.0)
    up = tf.SO3(np.asarray(viser_scene.trunk_rotation(80.0))).apply(np.array([0, 0, 1.0]))
    assert math.degrees(math.atan2(up[2], up[0])) == pytest.approx(80.0)   # leaning forward: 10 deg


def test_torque_colour_runs_from_blue_through_grey_to_red():
    assert torque_colour(0) == (170, 170, 170)
    assert torque_colour(1000) == (215, 48, 39)
    assert torque_colour(-1000) == (49, 110, 200)
    assert torque_colour(math.nan) == (120, 120, 120)


@pytest.fixture(scope="module")
def scene():
    s = LegScene("127.0.0.1", free_port())
    yield s
    s.stop()


def test_updates_reuse_the_scene_handles(scene):
    n = scene.node_count()
    assert n >= 15
    for i in range(2000):
        scene.show(90 + 20 * math.sin(i / 50), 30 + 30 * math.sin(i / 40), 95, 80, 1 + i % 4, i % 80 - 40.0)
    assert scene.node_count() == n
    assert scene.prosthetic.joint.color != (170, 170, 170)
    assert "θ" in scene.label.text


def test_the_label_names_the_knee_angle_the_body_shows(scene):
    """Label and pose of one update agree (a label kept at a slower rate said "knee 41°" over a straight knee);
    the label is in symbols, the same in every language, and marks a fall."""
    for knee in (41.0, 2.0, 17.4, 63.0, 0.0):
        scene.show(95.0, knee, 90, 85, 3, 12.0)
        assert scene.label.text == f"3 · θ {knee:.0f}° · τ +12 Nm"
        assert scene.prosthetic.knee.wxyz == pytest.approx(viser_scene.leg_rotations(95.0, knee)[1])
    scene.show(95.0, 5.0, 90, 85, 1, float("nan"), fallen=True)
    assert scene.label.text == "⚠ 1 · θ 5° · τ –"


def test_view_route_builds_the_url_from_the_real_port(scene):
    s = Store(":memory:")
    add_users(s)
    app = make_app(s, FakeController())
    c = TestClient(app, base_url="http://127.0.0.1:8000")
    assert c.get("/api/view").status_code == 401
    login(c, "viewer")
    assert c.get("/api/view").json() == {"available": False, "url": None}
    app.state.leg_scene = scene
    assert c.get("/api/view").json()["url"] == f"http://127.0.0.1:{scene.port}/?hideViserLogo"


def test_start_for_respects_the_setting():
    from types import SimpleNamespace
    app = SimpleNamespace(state=SimpleNamespace(settings=SimpleNamespace(view_3d=False)))
    assert viser_scene.start_for(app) is None


def test_normative_band_is_schwartz_over_the_gait_cycle():
    s = Store(":memory:")
    add_users(s)
    c = TestClient(make_app(s, FakeController()))
    assert c.get("/api/normative").status_code == 401
    login(c, "viewer")
    b = c.get("/api/normative", params={"speed_m_s": 1.3, "height_m": 1.75}).json()
    assert b["pct"][0] == 0 and b["pct"][-1] == 100 and len(b["mean_deg"]) == len(b["pct"])
    assert all(lo <= m <= hi for lo, m, hi in zip(b["minus_sd_deg"], b["mean_deg"], b["plus_sd_deg"], strict=True))
    assert 50 < max(b["mean_deg"]) < 75  # peak swing flexion
    assert c.get("/api/normative", params={"speed_m_s": 99}).status_code == 422


def test_the_whole_body_shows_trunk_hip_height_and_ground_contacts(scene):
    """A simulated patient's record poses the trunk, lifts the pelvis and marks the loaded heel and toe;
    a hardware record (no trunk, no contacts: NaN and -1) degrades to the two legs."""
    from controller.law.frames import Contact
    n = scene.node_count()
    scene.show(100, 10, 80, 75, 1, 5.0, hip_height_m=0.88, trunk_deg=84.0, foot_deg=-5.0, sound_foot_deg=20.0,
               contacts=Contact.PROSTHETIC_HEEL | Contact.SOUND_TOE)
    assert scene.trunk.visible and scene.pelvis.position[2] == pytest.approx(0.88)
    assert (scene.prosthetic.heel.visible, scene.prosthetic.toe.visible) == (True, False)
    assert (scene.sound.heel.visible, scene.sound.toe.visible) == (False, True)
    scene.show(90, 0, 90, 90, 1, 0.0, fallen=True)        # the hardware's defaults
    assert not scene.trunk.visible and scene.pelvis.position[2] == pytest.approx(viser_scene.HIP_HEIGHT_M)
    assert not any(x.visible for x in (scene.prosthetic.heel, scene.prosthetic.toe, scene.sound.heel, scene.sound.toe))
    assert scene.node_count() == n
