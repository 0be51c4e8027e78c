"""End to end over the real uvicorn server (lockstep): mode ``integral`` (seed 000, integral haptic cues).

A scripted client holds the master handle 8 cm along world +x from its rest point (λ₁ > 0: the
free control points, and with them the pre-grasp pose, orbit the wooden cube toward +x). From the
home pose this bends the future trajectory toward the wrist joint's (q5) limit within ~2.5 s; the
corrector then pulls the plan back and the operator feels it as a cue against the push, while the
gripper has not moved (u = 0, H at the current q = 0). Letting go leaves the corrector alone, which
clears the future cost. Also: the ``plan`` message's content, ``plan_reset`` and bad input.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from control.rotations import exp_so3, matrix_to_quat, quat_to_matrix
from server.client import ClientError, ConsoleClient, ConsoleConnection

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

PUSH_M = 0.08  # hand displacement along world +x (λ₁ ≈ 0.06 m/s)
CUE_N = 0.05  # a cue counts above this


def _plans(conn: ConsoleConnection) -> list[dict[str, Any]]:
    """The ``plan`` messages received since the last call (the client keeps them in ``plans``)."""
    plans = list(conn.plans)
    conn.plans.clear()
    return plans


def _check_plan_shape(plan: dict[str, Any], S: int | None = None) -> int:
    samples = plan["samples"]
    S = S or len(samples["positions"])
    assert S >= 2 and np.shape(samples["positions"]) == (S, 3) and np.shape(samples["wxyz"]) == (S, 4)
    assert np.allclose(np.linalg.norm(samples["wxyz"], axis=1), 1.0, atol=1e-9)
    assert np.shape(plan["H"]) == (S,)
    assert set(plan["H_terms"]) == {"joint_limits", "singularity"}
    assert all(np.shape(v) == (S,) for v in plan["H_terms"].values())
    np.testing.assert_allclose(np.add(*plan["H_terms"].values()), plan["H"], atol=1e-12)
    n = len(plan["control_points"]["positions"])
    assert n >= 5 and np.shape(plan["control_points"]["wxyz"]) == (n, 4)
    assert np.shape(plan["initial"]) == (S, 3)
    fp = plan["final_pose"]
    assert len(fp["position"]) == 3 and abs(np.linalg.norm(fp["wxyz"]) - 1.0) < 1e-9
    assert isinstance(plan["key"], str) and 0.0 <= plan["u"] <= 1.0
    return S


def test_push_toward_a_joint_limit_is_pushed_back_and_corrected(api_url: str) -> None:
    client = ConsoleClient(api_url, timeout=60.0)
    sid = client.create_session(clock="lockstep", seed=0, mode="integral")
    with client.connect(sid) as conn:
        conn.take_control()
        st = conn.step(20)  # the corrector has run twice
        assert st["mode"] == "integral" and st["selected_object"] == "wooden_cube"
        assert st["mode_state"]["target"] == "object"
        plans = _plans(conn)
        assert plans, "no plan message after the first steps"
        plan = plans[-1]
        assert plan["evaluated"] is True and plan["u"] == 0.0
        S = _check_plan_shape(plan)
        p_s = np.array(st["slave"]["position"])
        obj = np.array(plan["object"])
        np.testing.assert_allclose(plan["samples"]["positions"][0], p_s, atol=2e-3)  # starts at the gripper
        np.testing.assert_allclose(plan["initial"], plan["samples"]["positions"], atol=1e-9)  # not bent yet
        assert np.linalg.norm(np.array(plan["final_pose"]["position"]) - obj) == pytest.approx(0.15, abs=1e-6)
        np.testing.assert_allclose(plan["final_pose"]["position"], plan["control_points"]["positions"][-1])
        assert max(plan["H"]) == 0.0 and st["H"] == 0.0
        plan_id = plan["plan_id"]

        # hold the handle displaced along +x: λ₁ > 0 bends the future trajectory
        h0 = np.array(st["hand"]["position"])
        p_rest = np.array(st["master"]["position"])
        wxyz = st["hand"]["wxyz"]
        conn.hand_pose((h0 + [PUSH_M, 0.0, 0.0]).tolist(), wxyz)
        rows = []
        for _ in range(45):  # 4.5 s
            st = conn.step(100)
            got = _plans(conn)
            assert got, "a bent and corrected plan must be re-sent"
            plan = got[-1]
            ms = st["mode_state"]
            rows.append(
                {
                    "H_plan": max(plan["H"]),
                    "H_JL_plan": max(plan["H_terms"]["joint_limits"]),
                    "f": np.array(ms["f"]),
                    "lam": np.array(ms["lambda"]),
                    "y": np.array(st["master"]["position"]) - p_rest,
                    "tau": np.array(st["tau"]),
                    "tau_c": np.array(st["tau_c"]),
                    "H_now": st["H"],
                    "H_terms": st["H_terms"],
                    "u": ms["u"],
                    "plan_id": ms["plan_id"],
                }
            )
        assert all(r["plan_id"] == plan_id and r["u"] == 0.0 for r in rows)
        assert all(r["lam"][0] > 0.03 for r in rows[5:]), "the push did not command λ₁"
        _check_plan_shape(plan, S)
        # bent: the future trajectory left the straight initial plan
        bent = np.linalg.norm(np.array(plan["samples"]["positions"]) - np.array(plan["initial"]), axis=1)
        assert bent.max() > 0.05

        warned = [i for i, r in enumerate(rows) if r["H_plan"] > 0.0 and np.linalg.norm(r["f"]) > CUE_N]
        assert warned, f"no cue although the plan's H rose to {max(r['H_plan'] for r in rows):.3g}"
        k = warned[0]
        assert k >= 10, "the plan hit a limit before any bending: wrong scene?"
        # the cue comes BEFORE the gripper gets there: H at the current q is 0 while the plan's is > 0
        for r in rows[k:]:
            assert r["H_now"] == 0.0 and r["H_terms"] == {"joint_limits": 0.0, "singularity": 0.0}
        assert rows[k]["H_JL_plan"] > 0.0  # a joint limit (q5, the wrist), not a singularity
        # it pushes the handle back: f₁ against the +x push, and so is the rendered PSPM spring
        assert all(r["f"][0] < 0.0 for r in rows[k:] if np.linalg.norm(r["f"]) > CUE_N)
        peak_f = min(r["f"][0] for r in rows[k:])
        assert peak_f < -1.0
        assert min(r["tau_c"][0] for r in rows[k:]) < -0.5
        y_before = rows[k - 1]["y"][0]
        assert y_before > 0.05
        assert min(r["y"][0] for r in rows[k:]) < y_before - 0.002  # the handle moved back
        # the force on the handle along x is more negative than the soft spring alone (−K_M y)
        assert min(r["tau"][0] + 60.0 * r["y"][0] for r in rows[k:]) < -0.5

        # the corrector reduces the future cost while the operator still pushes ...
        peak = max(r["H_plan"] for r in rows)
        i_peak = int(np.argmax([r["H_plan"] for r in rows]))
        assert i_peak < len(rows) - 5, "the plan's cost was still rising at the end of the push"
        assert rows[-1]["H_plan"] < 0.6 * peak, (peak, rows[-1]["H_plan"])
        # ... and clears it once the hand lets go (λ = 0: only the corrector moves the plan)
        conn.hand_pose(h0.tolist(), wxyz)
        after = []
        for _ in range(25):
            st = conn.step(100)
            got = _plans(conn)
            if got:
                plan = got[-1]
            after.append((max(plan["H"]), st["mode_state"]["lambda"]))
        assert all(lam == [0.0, 0.0, 0.0] for _, lam in after[5:])
        H_after = [h for h, _ in after]
        assert H_after[-1] < 0.02 * peak, (peak, H_after)
        assert H_after[-1] <= H_after[5] <= H_after[0] + 1e-12
        assert np.linalg.norm(st["mode_state"]["f"]) < 0.1
    client.delete_session(sid)


def test_plan_reset_and_bad_input(api_url: str) -> None:
    client = ConsoleClient(api_url, timeout=60.0)
    sid = client.create_session(clock="lockstep", seed=0, mode="integral")
    with client.connect(sid) as conn:
        conn.take_control()
        st = conn.step(20)
        plan = _plans(conn)[-1]
        plan_id = plan["plan_id"]
        h0, wxyz = st["hand"]["position"], st["hand"]["wxyz"]
        # bend the plan and move along it a little (turn the handle about z: λ_u > 0)
        R = exp_so3(np.array([0.0, 0.0, 0.36])) @ quat_to_matrix(np.array(wxyz))  # 0.36 rad about world z
        q = matrix_to_quat(R)
        conn.hand_pose((np.array(h0) + [0.0, 0.05, 0.0]).tolist(), q.tolist())
        st = conn.step(1000)
        assert st["mode_state"]["u"] > 0.05 and st["mode_state"]["lambda"][1] > 0.02
        bent = _plans(conn)[-1]
        assert bent["plan_id"] == plan_id and bent["u"] > 0.05
        conn.hand_pose(h0, wxyz)
        conn.step(300)
        _plans(conn)

        # plan_reset: acked, a new straight plan from the gripper's pose now
        conn.plan_reset()
        st = conn.step(20)
        new = _plans(conn)[-1]
        assert new["plan_id"] == plan_id + 1 == st["mode_state"]["plan_id"]
        assert new["u"] == 0.0 and st["mode_state"]["u"] == 0.0 and new["evaluated"] is True
        _check_plan_shape(new)
        np.testing.assert_allclose(new["samples"]["positions"][0], st["slave"]["position"], atol=2e-3)
        np.testing.assert_allclose(new["initial"], new["samples"]["positions"], atol=1e-9)
        d = np.linalg.norm(np.array(new["final_pose"]["position"]) - np.array(new["object"]))
        assert d == pytest.approx(0.15, abs=1e-6)

        # bad input in mode integral: an unknown field; nothing changes
        conn.send({"type": "plan_reset", "now": True})
        err = conn.expect_error(timeout=5.0)
        assert err["code"] == "bad_message", err
        st = conn.step(10)
        assert st["mode_state"]["plan_id"] == plan_id + 1

        # plan_reset in mode teleop: bad_message, nothing changes
        conn.mode("teleop")
        conn.step(1000)  # settle
        _plans(conn)
        st_a = conn.step(100)
        st0 = conn.step(100)
        assert st0["mode"] == "teleop" and "plan_id" not in st0["mode_state"]
        with pytest.raises(ClientError) as exc:
            conn.plan_reset()
        assert exc.value.code == "bad_message" and exc.value.of == "plan_reset"
        assert "integral" in exc.value.message
        st1 = conn.step(100)
        assert st1["mode"] == "teleop"
        # nothing moved but the slow settling of teleop that was going on before it
        drift0 = np.subtract(st0["q"], st_a["q"])
        drift1 = np.subtract(st1["q"], st0["q"])
        assert np.abs(drift1).max() < 1e-4
        np.testing.assert_allclose(drift1, drift0, atol=5e-6)
        assert not _plans(conn), "a plan message in mode teleop"
        assert not conn.errors, conn.errors
        # back to integral: a fresh plan again
        conn.mode("integral")
        st = conn.step(20)
        again = _plans(conn)
        assert again and again[-1]["plan_id"] >= 1 and st["mode_state"]["target"] == "object"
    client.delete_session(sid)
