"""Training metrics from a record (server.training_metrics), on a record built by hand."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from control.min_jerk import min_jerk
from control.sparc import sparc
from perception.tracker import PoseEstimate
from records import columns as rc
from records.reader import read_record
from records.recorder import Recorder
from server.camera_arm import CameraStep
from server.errors import ConfigError
from server.training_metrics import MetricParams, record_metrics

N, DT = 1000, 0.001


def _estimate(visible: bool) -> PoseEstimate:
    return PoseEstimate(np.zeros(3), np.array([1.0, 0, 0, 0]), visible, 0.0, np.zeros(2))


def _record(path: Path) -> Path:
    cols = rc.base_columns()
    ix = {c: i for i, c in enumerate(cols)}
    rows = np.zeros((N, len(cols)))
    rows[100:200, ix["hand_wrench_fx"]] = 12.0  # 0.1 s above 10 N
    rows[300:400, ix["hand_wrench_fy"]] = 9.0  # below
    rows[500:550, ix["H"]] = 0.5  # 0.05 s in a margin
    rows[600:620, ix["clutch"]] = 1.0
    rows[700:710, ix["clutch"]] = 1.0  # two engagements
    rows[:, ix["master_p_x"]] = np.linspace(0.0, 0.09, N)  # 0.09 of a 0.9 m wide workspace
    rows[:, ix["slave_p_x"]] = [0.2 * min_jerk(k / (N - 1)) for k in range(N)]
    rec = Recorder(path, {"id": "t", "dt": DT}, dt=DT)
    rec.segment(cols, "teleop", 0)
    rec.rows(0, 0.0, rows.astype(np.float32))
    rec.event(250, "release", {"object": "wooden_cube", "in_bin": False})
    rec.event(800, "release", {"object": "l_shape_small", "in_bin": True})
    for tick, visible in ((0, True), (300, False), (400, True)):
        step = CameraStep(1, None, {"wooden_cube": _estimate(visible)}, "wooden_cube", None, True)
        rec.blob(tick, "job", {"job": "camera", "type": "CameraStep"}, step)
    rec.close({"reason": "stopped"})
    return path


def test_metrics_of_a_hand_built_record(tmp_path: Path) -> None:
    m = record_metrics(read_record(_record(tmp_path / "t.tcr")))
    assert m["force_over_s"] == pytest.approx(0.1)
    assert m["h_warning_s"] == pytest.approx(0.05)
    assert m["clutch_count"] == 2.0
    assert m["drops"] == 1.0
    assert m["workspace_range"] == pytest.approx(0.1 / 3, rel=1e-5)
    assert m["out_of_view_s"] == pytest.approx(0.1)
    speed = np.abs(np.diff([0.2 * min_jerk(k / (N - 1)) for k in range(N)])) / DT
    assert m["sparc"] == pytest.approx(sparc(speed, 1 / DT), abs=1e-4)
    assert -1.6 < m["sparc"] < -1.3  # one minimum-jerk reach
    # a lower force threshold counts the 9 N stretch too
    assert record_metrics(read_record(tmp_path / "t.tcr"), MetricParams(force_threshold_N=8.0))[
        "force_over_s"
    ] == pytest.approx(0.2)


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ConfigError):
        MetricParams(force_threshold_N=0.0)
    with pytest.raises(ConfigError):
        MetricParams(h_warning=math.nan)
    with pytest.raises(ConfigError):
        MetricParams(workspace_half_m=(0.1, 0.0, 0.1))
