"""A recorded trial played back (``server.replay``): its snapshots are the live ones of the same
ticks, up to the record's float32 values and the fingers (each at half the recorded width)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server import protocol as P
from server.replay import Replay, _peaks
from server.sessions import SessionManager


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, dict[int, Any], str]]:
    """A lockstep trial in which the hand moves down and aside; the live snapshots every 250 ms."""
    m = SessionManager(data_dir=tmp_path_factory.mktemp("replay"))
    m.start()
    try:
        s = m.create(scene="romans_cell", clock="lockstep")
        cid = s.connect()
        s.handle(cid, P.TakeControl())
        s.handle(cid, P.TrialStart(task="cube", operator="ana"))
        p0 = np.array(s.snapshot().hand.position)
        wxyz = tuple(float(v) for v in s.snapshot().hand.wxyz)
        live: dict[int, Any] = {}
        for k in range(200):
            pos = p0 + (k / 200) * np.array([0.1, -0.2, -0.2])
            s.handle(cid, P.HandPose(position=(float(pos[0]), float(pos[1]), float(pos[2])), wxyz=wxyz))
            snap = s.step(cid, 10)
            if k % 25 == 24:
                live[snap.tick] = snap
        live_trial = s.summary()["trial"]  # what the instructor's list shows of the running trial
        assert live_trial["active"] and live_trial["operator"] == "ana" and live_trial["elapsed_s"] > 1.5
        assert live_trial["path_m"] > 0.1 and live_trial["collisions"] >= 0 and live_trial["peak_force_N"] > 0.0
        assert live_trial["id"] == s.snapshot().recording.trial_id
        s.handle(cid, P.TrialStop())
        s.step(cid, 2)
        assert s.summary()["trial"] is None
        tid = s.snapshot().trial_summary["id"]
        yield m.scene("romans_cell"), live, str(m.store.get_trial(tid)["record_path"])
    finally:
        m.stop()


def test_replayed_snapshots_are_the_live_ones(recorded: tuple[Any, dict[int, Any], str]) -> None:
    scene, live, path = recorded
    r = Replay(Path(path), scene)
    assert 1.9 < r.duration_s < 2.1
    fingers = set(scene.finger_geom_ids)
    others = [g for g in range(scene.mj_model.ngeom) if g not in fingers]
    moved = False
    for tick, snap in live.items():
        t = r.time_of_tick(tick)
        got = r.snapshot_at(t)
        assert got.tick == tick and got.mode == snap.mode
        np.testing.assert_allclose(got.q, snap.q, atol=1e-6)
        # The live geom poses are MuJoCo's of the step's start (mj_step integrates qpos after its
        # kinematics): one tick behind q, a fraction of a millimetre at these speeds. The replay's
        # are of the recorded q itself.
        np.testing.assert_allclose(got.geom_xpos[others], snap.geom_xpos[others], atol=1e-3)
        np.testing.assert_allclose(np.abs(np.sum(got.geom_wxyz * snap.geom_wxyz, axis=1))[others], 1.0, atol=1e-5)
        np.testing.assert_allclose(got.geom_xpos[list(fingers)], snap.geom_xpos[list(fingers)], atol=3e-3)
        for a, b in ((got.hand, snap.hand), (got.master, snap.master), (got.slave, snap.slave)):
            np.testing.assert_allclose(a.position, b.position, atol=1e-5)
        np.testing.assert_allclose(got.tau, snap.tau, atol=1e-4, rtol=1e-5)
        np.testing.assert_allclose(got.vibration, snap.vibration, atol=1e-6)
        assert got.H == pytest.approx(snap.H, rel=1e-5, abs=1e-7)
        moved |= bool(np.linalg.norm(snap.slave.position - r.snapshot_at(0.0).slave.position) > 0.05)
    assert moved  # the trial did move the arm: the comparison is not of a still scene
    # Before the first row and after the last: the ends, not an error.
    assert r.snapshot_at(-5.0).tick == r.snapshot_at(0.0).tick
    assert r.snapshot_at(99.0).t == pytest.approx(r.duration_s)
    # The plots' series: the signals at evenly spaced times of the window.
    s = r.series(0.5, 1.5, ("H", "|tau|"), points=11)
    np.testing.assert_allclose(s["t"], np.linspace(0.5, 1.5, 11))
    k = r.snapshot_at(1.0)
    assert s["|tau|"][5] == pytest.approx(float(np.linalg.norm(k.tau[:3])), rel=1e-5, abs=1e-7)
    assert [e.t for e in r.events] == sorted(e.t for e in r.events)


def test_cue_peaks_are_the_largest_separated_maxima() -> None:
    t = np.arange(0.0, 10.0, 0.01)
    y = (
        3.0 * np.exp(-((t - 2.0) ** 2) / 0.01)
        + 2.0 * np.exp(-((t - 2.4) ** 2) / 0.01)
        + 1.5 * np.exp(-((t - 7.0) ** 2) / 0.01)
    )
    assert [round(float(t[k]), 2) for k in _peaks(t, y, 1.0, 1.0, 8)] == [2.0, 7.0]  # 2.4 is within 1 s of 2.0
    assert [round(float(t[k]), 2) for k in _peaks(t, y, 1.0, 0.2, 8)] == [2.0, 2.4, 7.0]
    assert [round(float(t[k]), 2) for k in _peaks(t, y, 1.6, 0.2, 8)] == [2.0, 2.4]  # the floor
    assert _peaks(t, y, 1.0, 0.2, 1) == [200]
    assert _peaks(t[:2], y[:2], 0.0, 1.0, 8) == []
