"""The planar whole body as MJCF: Winter's segments scaled by height and mass.

Sagittal plane, x forward, z up. The trunk (HAT, Winter 0.678 M) carries the root joints
(slide x, slide z, pitch); each leg hangs from the hip: thigh, shank, foot. The prosthetic
side has the prosthesis' shank and foot (mass and inertia given, not Winter's), a passive
ankle (the prosthetic foot's roll-over stiffness), a stiff mechanical knee stop, and a
bounded hip-hiking slide between trunk and residual thigh (the sagittal stand-in for
circumduction). Every foot has a heel and a toe sphere with a touch sensor, so contact tells
heel from toe. Only foot spheres and the segment capsules collide, and only with the floor.

Joint order (qpos = qvel indices): root_x, root_z, pitch, p_hike, p_hip, p_knee, p_ankle,
s_hip, s_knee, s_ankle. Hinges use axis -y (counter-clockwise seen with x right, z up, as
Winter's absolute angles), except the knees, +y, so knee flexion is positive.
"""

from __future__ import annotations

from dataclasses import dataclass

from ...law.dynamics import winter_table

# qpos / qvel indices
Q_X, Q_Z, Q_PITCH, Q_HIKE, Q_P_HIP, Q_P_KNEE, Q_P_ANKLE, Q_S_HIP, Q_S_KNEE, Q_S_ANKLE = range(10)
NQ = 10
# actuators (ctrl indices), all torque (or force for the hike) motors with gear 1
A_P_HIP, A_S_HIP, A_S_KNEE, A_S_ANKLE, A_P_KNEE, A_HIKE = range(6)
NU = 6
# touch sensors
S_P_HEEL, S_P_TOE, S_S_HEEL, S_S_TOE = range(4)
#: geoms that may touch the floor while walking (the four foot spheres); more contacts: a fall
FOOT_CONTACTS = 4


@dataclass(frozen=True)
class BodyGeometry:
    """Segment lengths (m), masses (kg) and inertias about the COM (kg m^2) of one body."""

    height_m: float
    mass_kg: float
    hip_height_m: float
    L_t: float
    L_s: float
    L_hat: float
    ankle_height_m: float
    foot_length_m: float
    heel_back_m: float
    m_hat: float
    c_hat: float          # COM above the hip
    I_hat: float
    m_t: float
    c_t: float            # COM below the hip
    I_t: float
    m_s: float
    c_s: float            # COM below the knee
    I_s: float
    m_f: float
    I_f: float
    m_ps: float           # prosthetic shank
    c_ps: float
    I_ps: float
    m_pf: float           # prosthetic foot
    I_pf: float
    toe_radius_m: float


def geometry(height_m: float, mass_kg: float, prosthesis_shank_kg: float, prosthesis_shank_com_m: float,
             prosthesis_shank_inertia_kgm2: float, prosthesis_foot_kg: float) -> BodyGeometry:
    """Winter (2009) Table 4.1 / Fig. 4.1 scaled to ``height_m`` and ``mass_kg``."""
    w = winter_table()
    H, M = height_m, mass_kg

    def seg(name, L):
        a = w[name]
        m = a.mass_fraction * M
        return m, a.com_fraction_from_proximal * L, m * (a.rog_com_fraction * L) ** 2

    L_t = w["thigh"].length_fraction_of_height * H
    L_s = w["leg_shank"].length_fraction_of_height * H
    L_hat = w["HAT"].length_fraction_of_height * H
    Lf = w["foot"].length_fraction_of_height * H
    m_hat, c_hat, I_hat = seg("HAT", L_hat)
    m_t, c_t, I_t = seg("thigh", L_t)
    m_s, c_s, I_s = seg("leg_shank", L_s)
    m_f, _, I_f = seg("foot", Lf)
    r = 0.02
    return BodyGeometry(
        height_m=H, mass_kg=M, hip_height_m=0.530 * H, L_t=L_t, L_s=L_s, L_hat=L_hat,
        ankle_height_m=0.039 * H, foot_length_m=Lf, heel_back_m=0.25 * Lf,
        m_hat=m_hat, c_hat=c_hat, I_hat=I_hat, m_t=m_t, c_t=c_t, I_t=I_t, m_s=m_s, c_s=c_s, I_s=I_s,
        m_f=m_f, I_f=I_f, m_ps=prosthesis_shank_kg, c_ps=prosthesis_shank_com_m, I_ps=prosthesis_shank_inertia_kgm2,
        m_pf=prosthesis_foot_kg, I_pf=prosthesis_foot_kg * (0.475 * Lf) ** 2, toe_radius_m=r)


def _inertial(pos_z: float, m: float, I: float) -> str:
    return f'<inertial pos="0 0 {pos_z:.5f}" mass="{m:.5f}" diaginertia="{I:.6f} {I:.6f} {I:.6f}"/>'


def _foot(side: str, g: BodyGeometry, m: float, I: float) -> str:
    r = g.toe_radius_m
    zc = -(g.ankle_height_m - r)
    xh, xt = -g.heel_back_m, g.foot_length_m - g.heel_back_m
    return f"""<inertial pos="{(xh + xt) / 2:.5f} 0 {zc / 2:.5f}" mass="{m:.5f}" diaginertia="{I:.6f} {I:.6f} {I:.6f}"/>
            <geom name="{side}_heel" type="sphere" size="{r}" pos="{xh:.5f} 0 {zc:.5f}" contype="2" conaffinity="1"/>
            <geom name="{side}_toe" type="sphere" size="{r}" pos="{xt:.5f} 0 {zc:.5f}" contype="2" conaffinity="1"/>
            <geom type="capsule" size="{0.6 * r}" fromto="{xh:.5f} 0 {zc:.5f} {xt:.5f} 0 {zc:.5f}"
                  contype="0" conaffinity="0"/>
            <site name="{side}_heel" type="sphere" size="{1.6 * r}" pos="{xh:.5f} 0 {zc:.5f}"/>
            <site name="{side}_toe" type="sphere" size="{1.6 * r}" pos="{xt:.5f} 0 {zc:.5f}"/>"""


def mjcf(g: BodyGeometry, *, knee_stop_min_deg: float, knee_stop_max_deg: float, prosthetic_ankle_nm_rad: float,
         prosthetic_ankle_nms_rad: float, hike_max_m: float, prosthetic_ankle_rest_deg: float = 0.0,
         friction: float = 1.0) -> str:
    """The model as MJCF text (1 ms step, implicitfast)."""
    cap = 0.04
    limit = 'solreflimit="0.002 1" solimplimit="0.95 0.99 0.001"'

    def leg(side: str, m_s, c_s, I_s, m_f, I_f, knee_range, ankle) -> str:
        hike = (f'<joint name="{side}_hike" type="slide" axis="0 0 1" range="0 {hike_max_m:.4f}" limited="true" '
                f'{limit} damping="20"/>') if side == "p" else ""
        return f"""
      <body name="{side}_thigh" pos="0 0 0">
        {hike}
        <joint name="{side}_hip" type="hinge" axis="0 -1 0" range="-60 120" limited="true"/>
        {_inertial(-g.c_t, g.m_t, g.I_t)}
        <geom type="capsule" size="{cap}" fromto="0 0 -0.05 0 0 {-g.L_t + 0.05:.5f}" contype="2" conaffinity="1"/>
        <body name="{side}_shank" pos="0 0 {-g.L_t:.5f}">
          <joint name="{side}_knee" type="hinge" axis="0 1 0" range="{knee_range[0]} {knee_range[1]}"
                 limited="true" {limit}/>
          {_inertial(-c_s, m_s, I_s)}
          <geom type="capsule" size="{cap * 0.8}" fromto="0 0 -0.03 0 0 {-g.L_s + 0.06:.5f}"
                contype="2" conaffinity="1"/>
          <body name="{side}_foot" pos="0 0 {-g.L_s:.5f}">
            <joint name="{side}_ankle" type="hinge" axis="0 -1 0" range="-40 30" limited="true" {ankle}/>
            {_foot(side, g, m_f, I_f).strip()}
          </body>
        </body>
      </body>"""

    p_ankle = (f'stiffness="{prosthetic_ankle_nm_rad:.2f}" damping="{prosthetic_ankle_nms_rad:.2f}" '
               f'springref="{prosthetic_ankle_rest_deg:.2f}"')
    s_ankle = 'damping="1"'
    z0 = g.hip_height_m
    return f"""<mujoco model="virtual_patient">
  <compiler angle="degree" inertiafromgeom="false"/>
  <option timestep="0.001" integrator="implicitfast"/>
  <default><geom friction="{friction} 0.01 0.0001" solref="0.008 1" condim="3" rgba="0.7 0.7 0.7 1"/>
    <joint damping="0.5" armature="0.01"/></default>
  <worldbody>
    <geom name="floor" type="plane" size="500 2 0.1" contype="1" conaffinity="2"/>
    <body name="trunk" pos="0 0 {z0:.5f}">
      <joint name="root_x" type="slide" axis="1 0 0" damping="0" armature="0"/>
      <joint name="root_z" type="slide" axis="0 0 1" damping="0" armature="0"/>
      <joint name="pitch" type="hinge" axis="0 -1 0" damping="0" armature="0"/>
      {_inertial(g.c_hat, g.m_hat, g.I_hat)}
      <geom type="capsule" size="0.08" fromto="0 0 0.1 0 0 {g.L_hat:.5f}" contype="2" conaffinity="1"/>
      {leg("p", g.m_ps, g.c_ps, g.I_ps, g.m_pf, g.I_pf, (knee_stop_min_deg, knee_stop_max_deg), p_ankle)}
      {leg("s", g.m_s, g.c_s, g.I_s, g.m_f, g.I_f, (0, 150), s_ankle)}
    </body>
  </worldbody>
  <actuator>
    <motor name="p_hip" joint="p_hip" gear="1"/>
    <motor name="s_hip" joint="s_hip" gear="1"/>
    <motor name="s_knee" joint="s_knee" gear="1"/>
    <motor name="s_ankle" joint="s_ankle" gear="1"/>
    <motor name="p_knee" joint="p_knee" gear="1"/>
    <motor name="p_hike" joint="p_hike" gear="1"/>
  </actuator>
  <sensor>
    <touch site="p_heel"/><touch site="p_toe"/><touch site="s_heel"/><touch site="s_toe"/>
  </sensor>
</mujoco>
"""
