"""One loader for Winter's tables: what the replay emulator and the CLME training read from it."""

import csv
from pathlib import Path

import numpy as np
import pytest

from controller.hw.emulators.replay import Gait
from controller.models import clme_train
from controller.sim.gait import WINTER_A3_FILE, read_table, winter_a3

DATA = Path(__file__).resolve().parents[2] / "controller" / "sim" / "data"


def _rows() -> list[dict[str, str]]:
    with (DATA / WINTER_A3_FILE).open(newline="") as f:
        return list(csv.DictReader(f))


def test_table_a3_columns_are_the_csv_values():
    rows = _rows()
    a3 = winter_a3()
    assert len(a3["time_s"]) == len(rows) == 106
    for k in rows[0]:
        expected = [r[k] for r in rows] if k == "event" else [float(r[k]) for r in rows]
        assert a3[k].tolist() == expected, k


def test_the_replayed_stride_is_toe_off_to_toe_off_of_the_csv():
    rows = _rows()
    tor = [i for i, r in enumerate(rows) if r["event"] == "TOR"]
    stride = rows[tor[0]:tor[1] + 1]
    g = Gait()
    t0 = float(stride[0]["time_s"])
    assert g.t0 == t0 and g.period_s == float(stride[-1]["time_s"]) - t0
    assert g.t == [float(r["time_s"]) - t0 for r in stride]
    assert g.cols["thigh_omega_rad_s"] == [float(r["thigh_omega_rad_s"]) for r in stride]
    assert g.stand["foot"][0] == float(stride[len(stride) // 3]["foot_theta_deg"])


def test_training_reads_the_same_table_from_another_directory(tmp_path):
    (tmp_path / WINTER_A3_FILE).write_bytes((DATA / WINTER_A3_FILE).read_bytes())
    a, b = read_table(WINTER_A3_FILE, tmp_path), winter_a3()
    assert all(np.array_equal(a[k], b[k]) for k in b)
    w = clme_train.load_winter(tmp_path)
    assert w.residual[0, 0] == float(_rows()[27]["thigh_theta_deg"])   # frame 28, heel contact


def test_a_missing_table_says_where_to_find_one(tmp_path):
    with pytest.raises(FileNotFoundError, match="--data DIR"):
        read_table(WINTER_A3_FILE, tmp_path)
