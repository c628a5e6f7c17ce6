"""The swing bench: what a hip can do for the prosthetic knee between toe-off and heel strike."""

import numpy as np

from controller.sim.patient import body as B
from controller.sim.patient.human import HumanParams
from controller.sim.patient.plant import PatientOptions
from controller.sim.patient.swing import SwingBench, cost, swing

#: a physiological swing's hip moment shape (flexion early, extension late), Nm/kg
PHYSIOLOGICAL = [0.5, 0.3, 0.0, -0.3, -0.5, -0.3, 0.0]


def test_table_i_state_4_damper_keeps_the_knee_flexed_where_neurimp_lets_it_extend():
    visc = swing("viscimp", PHYSIOLOGICAL, 0.6)
    neur = swing("neurimp", PHYSIOLOGICAL, 0.6)
    for ch in (visc, neur):
        assert ch["knee_deg"].max() > 50.0          # both leave swing flexion (3 -> 4)
        assert (ch["gait_state"] == 4).any()
    # ViscImp's B = 0.2 Nms/deg holds the knee: still in state 4 and well flexed at heel strike
    assert visc["gait_state"][-1] == 4
    assert visc["knee_deg"][-1] > 15.0
    # NeurImp's b_i = 0.02 Nms/deg lets the same hip extend it past the 4 -> 1 threshold
    assert neur["knee_deg"][-1] < 15.0
    assert cost(neur) < cost(visc)


def test_the_bench_holds_the_trunk_still_and_drives_only_the_prosthetic_hip():
    bench = SwingBench(PatientOptions(subject="S1", noise=False, human=HumanParams()))
    bench.hip_torque_nm = 40.0
    from controller.law.frames import Command

    q0 = bench.data.qpos.copy()
    for _ in range(100):
        bench.write(Command())
    q = bench.data.qpos
    assert q[B.Q_X] == 0.0 and q[B.Q_PITCH] == 0.0 and q[B.Q_Z] == 0.3
    assert q[B.Q_P_HIP] - q0[B.Q_P_HIP] > 0.05      # 40 Nm of flexion swings the thigh forward
    assert np.all(bench.data.ctrl[[B.A_S_HIP, B.A_S_KNEE, B.A_S_ANKLE]] == 0.0)
