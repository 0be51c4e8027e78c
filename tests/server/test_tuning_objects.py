"""Session features of issue 3 that need no scan: live tuning, object subsets, select_object."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import scenes
from server import protocol as P
from server import tuning
from server.errors import BadMessage, OutOfRange, UnknownObject
from server.session import Session
from tests.server.cellrig import LocalCell


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def lockstep(scene: scenes.Scene, tmp_path: Path, **kw: object) -> tuple[Session, str]:
    s = Session(scene, clock="lockstep", data_dir=tmp_path, **kw)  # type: ignore[arg-type]
    cid = s.connect()
    s.handle(cid, P.TakeControl(type="take_control"))
    return s, cid


def tune(**params: float | bool | str) -> P.Tune:
    return P.Tune(type="tune", params=params)


def test_tuning_table_defaults_are_valid() -> None:
    d = tuning.defaults()
    assert tuning.validate(d, {}) == d
    for t in tuning.TUNABLES.values():
        if t.kind == "number":
            assert t.lo <= float(t.default) <= t.hi, t.name
    names = {row["name"] for row in tuning.table()}
    assert {"rho_p_N", "rho_theta_Nm", "d0_m", "dmax_m", "theta0_rad", "theta_max_rad", "mu_m_per_rad"} <= names
    assert {"nu_c", "nu_v", "B_lin_Ns_per_m", "B_rot_Nms_per_rad"} <= names


def test_tune_applies_to_the_mode(scene: scenes.Scene, tmp_path: Path) -> None:
    s, cid = LocalCell(scene, tmp_path), "c1"  # looks inside the cell: in-process
    s.handle(cid, tune(nu_c=0.2, B_lin_Ns_per_m=35.0, vibration_mode="directional"))
    s.step(cid, 1)
    assert s.tuning["nu_c"] == 0.2
    mode = s.mode
    assert mode.constraint_params.nu_c == 0.2  # type: ignore[attr-defined]
    assert mode.constraint_params.vibration_mode == "directional"  # type: ignore[attr-defined]
    assert mode.damping.B_lin_Ns_per_m == 35.0  # type: ignore[attr-defined]
    np.testing.assert_array_equal(mode.damping.B, [35.0] * 3 + [0.2] * 3)  # type: ignore[attr-defined]
    # the tuning survives a reset and a mode switch
    s.handle(cid, P.Reset(type="reset"))
    s.step(cid, 1)
    assert s.mode.constraint_params.nu_c == 0.2  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("params", "error"),
    [
        ({"rho_q": 1.0}, BadMessage),
        ({"rho_p_N": -1.0}, OutOfRange),
        ({"rho_p_N": 1e9}, OutOfRange),
        ({"rho_p_N": True}, BadMessage),
        ({"rho_p_N": "4"}, BadMessage),
        ({"guidance_variant": "smooth"}, OutOfRange),
        ({"guidance_fade": 1.0}, BadMessage),
        ({"d0_m": 0.08}, OutOfRange),  # above dmax_m = 0.07
        ({"theta0_rad": math.pi, "theta_max_rad": 1.0}, OutOfRange),
        ({"nu_c": 0.3, "dmax_m": 0.001}, OutOfRange),  # one bad entry rejects the whole message
    ],
)
def test_bad_tune_is_refused_and_changes_nothing(
    scene: scenes.Scene, tmp_path: Path, params: dict[str, object], error: type[Exception]
) -> None:
    s, cid = lockstep(scene, tmp_path)
    before = dict(s.tuning)
    q0 = s.snapshot().q.copy()
    with pytest.raises(error):
        s.handle(cid, P.Tune(type="tune", params=params))  # type: ignore[arg-type]
    snap = s.step(cid, 50)
    assert s.tuning == before
    np.testing.assert_allclose(snap.q, q0, atol=1e-6)


def test_queued_tunes_are_validated_against_each_other(scene: scenes.Scene, tmp_path: Path) -> None:
    s, cid = lockstep(scene, tmp_path)
    s.handle(cid, tune(dmax_m=0.2))
    s.handle(cid, tune(d0_m=0.1))  # valid only after the first one
    with pytest.raises(OutOfRange):
        s.handle(cid, tune(dmax_m=0.05))  # below the queued d0_m
    s.step(cid, 1)
    assert (s.tuning["d0_m"], s.tuning["dmax_m"]) == (0.1, 0.2)


def test_object_subset_parks_the_others(scene: scenes.Scene, tmp_path: Path) -> None:
    s, cid = lockstep(scene, tmp_path, objects=("wooden_cube",))
    snap = s.step(cid, 200)
    assert list(snap.objects) == ["wooden_cube"]
    assert snap.qpos is not None
    for o in scene.objects:
        z = float(snap.qpos[o.qpos_adr + 2])  # the free joint's z: the body origin
        assert (z > -0.01) == (o.name == "wooden_cube"), (o.name, z)
    s.handle(cid, P.Reset(type="reset", objects=("wooden_cube", "l_shape_small")))
    snap = s.step(cid, 200)
    assert set(snap.objects) == {"wooden_cube", "l_shape_small"}
    assert s.summary()["objects"] == ["wooden_cube", "l_shape_small"]


def test_object_names_are_checked(scene: scenes.Scene, tmp_path: Path) -> None:
    with pytest.raises(UnknownObject):
        Session(scene, clock="lockstep", data_dir=tmp_path, objects=("teapot",))
    s, cid = lockstep(scene, tmp_path, objects=("l_shape_large",))
    with pytest.raises(UnknownObject):
        s.handle(cid, P.Reset(type="reset", objects=("wooden_cube", "teapot")))
    with pytest.raises(BadMessage):
        s.handle(cid, P.TrialStart(type="trial_start", task="cube"))  # the cube is not on the table
    with pytest.raises(UnknownObject):
        s.handle(cid, P.SelectObject(type="select_object", object="wooden_cube"))
    s.handle(cid, P.SelectObject(type="select_object", object="l_shape_large"))
    snap = s.step(cid, 1)
    assert snap.selected_object == "l_shape_large"
    assert snap.state_message(cid)["selected_object"] == "l_shape_large"


def test_trial_all_counts_only_the_objects_on_the_table(scene: scenes.Scene, tmp_path: Path) -> None:
    s, cid = LocalCell(scene, tmp_path, objects=("wooden_cube", "cardboard_container")), "c1"
    s.handle(cid, P.TrialStart(type="trial_start", task="all"))
    s.step(cid, 1)
    assert s.trial is not None
    assert {o.name for o in s.trial.objects} == {"wooden_cube", "cardboard_container"}
