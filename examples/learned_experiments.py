"""Seed 003's experiment (§VI, Fig. 3-6) scripted over the websocket API: mode ``learned``.

The console runs headless in this process (``server.harness.serve_in_thread``), lockstep, seed 0,
the default scene; every operator is virtual and acts through the API only (``hand_pose``,
``gripper``, ``trial_start``/``trial_stop``, ``tune``, ``reset``, ``mode``); the analysis reads the
trials' records the store lists (``GET /trials/{id}``).

1. **Demonstrations** (Fig. 3): 20 reaches of the wooden cube on the table, the assistance off
   (τ = 0), each a trial tagged ``demonstration``: the hand from the home pose to 12 cm above the
   cube along a *biased* path (it bulges ``BIAS_M`` toward +y half way, as a habit of the
   demonstrator), with trial-to-trial variation (bulge ±1.5 cm, end ±5 mm, duration 1.6-2.4 s),
   then the gripper closes.
2. **I_0 before the run**: the leave-one-out information gains of the demonstrations (eq. 16 of
   each against the other 19, the console's own ``control.learned.information_gain`` on the same
   resampled features the mode uses); I_0 is set to their maximum: an execution is "informative"
   when it adds more than any demonstration of the taught condition did.
3. **Executions** (Fig. 4-6): the cube on the 16 cm box (``reset {fixture: "box"}``), mode
   ``learned``, ``learned_aggregate`` = ``always`` (the paper aggregated every execution). A virtual
   operator whose own preferred path goes straight (no bulge) to 12 cm above the cube *on the box*
   in 2 s, with a compliant hand (the study harness's equilibrium-point model: each 10 ms the hand
   yields a fraction ``COMPLIANCE`` of the handle's displacement from it, so a steady cue drags the
   hand along, while it moves the hand by ``VISUAL_GAIN`` of the gripper's error from its own plan:
   it gives way to the cue but sees where the gripper goes) and a last visual correction (the hand
   moves until the gripper is within 5 mm of its goal, pushing through the cue if it must), then
   closes the gripper; 5 iterations, each one aggregated into the dataset.

Writes ``docs/learned_fig3.png`` .. ``docs/learned_fig6.png`` and prints a table per iteration:
RMS(predicted mean − executed path), the roughness Σ‖Δ²μ‖² of the predicted mean, the mean
operator force |f_h| and torque |m_h| over the execution, and I (with I_0). ``docs/learned.md``
puts them beside the paper's.

    .venv/bin/python examples/learned_experiments.py        # about 2 minutes
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from control.learned import information_gain  # noqa: E402
from control.min_jerk import min_jerk  # noqa: E402
from records.reader import read_record  # noqa: E402
from server.client import ConsoleClient, ConsoleConnection  # noqa: E402
from server.demonstrations import Demonstration, demonstration_of  # noqa: E402
from server.harness import serve_in_thread  # noqa: E402
from server.metrics import MOTION_M  # noqa: E402
from server.sessions import SessionManager  # noqa: E402

N_DEMOS = 20
ITERATIONS = 5
ABOVE_M = 0.12  # the reach ends this far above the cube's bottom face
BIAS_M = 0.06  # the demonstrator's bulge toward +y half way
COMPLIANCE = 0.03  # fraction of the handle's displacement the hand yields to per 10 ms
VISUAL_GAIN = 0.02  # on the way: hand step per 10 ms toward the planned gripper position, of the error seen
CORRECTION_GAIN = 0.05  # the last correction: hand step per 10 ms, as a fraction of the gripper's error
CLOSE_ENOUGH_M = 0.005  # the gripper at the goal within this for 0.1 s: close
STEP_TICKS = 10
OFF = {"assist_constraints": False, "assist_guidance": False, "assist_mode_cue": False}
ON = dict.fromkeys(OFF, True)
DOCS = ROOT / "docs"


def path_point(a: np.ndarray, b: np.ndarray, bulge: np.ndarray, u: float) -> np.ndarray:
    """The point at phase ``u`` of the straight line a → b plus a bulge ``4u(1-u)·bulge``."""
    s = min_jerk(u)
    return a + s * (b - a) + 4.0 * s * (1.0 - s) * bulge


def wait_summary(conn: ConsoleConnection, n_before: int) -> dict[str, Any]:
    for _ in range(200):
        if len(conn.trials) > n_before:
            return conn.trials[-1]
        conn.step(STEP_TICKS)
    raise RuntimeError("no trial summary arrived")


def reach(
    conn: ConsoleConnection,
    goal: np.ndarray,
    bulge: np.ndarray,
    duration_s: float,
    *,
    tags: tuple[str, ...] = (),
    compliance: float = 0.0,
) -> dict[str, Any]:
    """One trial: from the home pose to ``goal`` along the operator's path, then the gripper
    closes. A compliant hand (``compliance`` > 0) yields to the handle's pull."""
    st = conn.step(20)
    n = len(conn.trials)
    conn.send({"type": "trial_start", "task": "cube", "tags": list(tags)})
    st = conn.step(50)
    start, wxyz = np.array(st["hand"]["position"]), st["hand"]["wxyz"]
    y = np.zeros(3)  # the hand's accumulated yield
    steps = int(round(duration_s * 1000 / STEP_TICKS))
    for k in range(1, steps + 1):  # the path: yielding to the pull felt, correcting what is seen
        plan = path_point(start, goal, bulge, k / steps)
        h = plan + y
        conn.hand_pose(h.tolist(), wxyz)
        st = conn.step(STEP_TICKS)
        if compliance:
            y = y + compliance * (np.array(st["master"]["position"]) - h)
            y = y + VISUAL_GAIN * (plan - np.array(st["slave"]["position"]))
    # the last correction (visual feedback, as the study harness's operator): the hand moves until
    # the gripper is at the goal, pushing through the cue if it must (integral action, 0.2 s)
    still = 0
    for _ in range(200):
        err = goal - np.array(st["slave"]["position"])
        still = still + 1 if np.linalg.norm(err) < CLOSE_ENOUGH_M else 0
        if still >= 10:
            break
        y = y + CORRECTION_GAIN * err
        conn.hand_pose((goal + y).tolist(), wxyz)
        st = conn.step(STEP_TICKS)
    conn.gripper("close")
    conn.step(300)
    conn.trial_stop()
    return wait_summary(conn, n)


def record_of(client: ConsoleClient, trial_id: str) -> Any:
    return read_record(Path(client.request("GET", f"/trials/{trial_id}")["record_path"]))


def hand_wrench(rec: Any, demo: Demonstration) -> tuple[float, float]:
    """Mean |f_h| (N) and |m_h| (N·m) over the execution's stretch (first motion to the closing)."""
    seg = rec.segments[0]
    t = seg.t
    f = np.stack([seg.column(f"hand_wrench_{s}") for s in ("fx", "fy", "fz")], axis=1).astype(float)
    m = np.stack([seg.column(f"hand_wrench_{s}") for s in ("tx", "ty", "tz")], axis=1).astype(float)
    p = np.stack([seg.column(f"slave_p_{a}") for a in "xyz"], axis=1).astype(float)
    moved = np.flatnonzero(np.linalg.norm(p - p[0], axis=1) > MOTION_M)
    i0 = int(moved[0]) if len(moved) else 0
    i1 = min(len(t) - 1, int(np.searchsorted(t, t[i0] + demo.duration_s)))
    return float(np.linalg.norm(f[i0 : i1 + 1], axis=1).mean()), float(np.linalg.norm(m[i0 : i1 + 1], axis=1).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(3)
    with tempfile.TemporaryDirectory() as tmp, serve_in_thread(SessionManager(data_dir=Path(tmp))) as url:
        client = ConsoleClient(url, timeout=120.0)
        sid = client.create_session(clock="lockstep", seed=0)
        with client.connect(sid) as conn:
            conn.take_control()
            st = conn.step(5)
            cube = np.array(st["objects"]["wooden_cube"]["position"])
            # 1. demonstrations, the cube on the table, the assistance off
            conn.tune(OFF)
            demos: list[Demonstration] = []
            for _ in range(N_DEMOS):
                conn.reset(seed=0)
                goal = cube + [0.0, 0.0, ABOVE_M] + rng.normal(scale=0.005, size=3)
                bulge = np.array([0.0, BIAS_M + rng.normal(scale=0.015), 0.0])
                s = reach(conn, goal, bulge, float(rng.uniform(1.6, 2.4)), tags=("demonstration",))
                demos.append(demonstration_of(record_of(client, s["id"])))
            S = np.stack([d.s for d in demos])
            X = np.stack([d.X for d in demos])
            # 2. I_0 from the demonstrations alone: the largest leave-one-out gain
            loo = [
                information_gain(np.delete(S, i, 0), np.delete(X, i, 0), S[i : i + 1], X[i : i + 1])
                for i in range(N_DEMOS)
            ]
            I0 = float(max(loo))
            # 3. executions with the cube on the box
            conn.tune({**ON, "learned_aggregate": "always", "learned_I0": min(I0, 1e6)})
            conn.mode("learned")
            rows = []
            for it in range(1, ITERATIONS + 1):
                conn.reset(seed=0, fixture="box")
                st = conn.step(300)  # the cube settles on the box; the fit for its context arrives
                box_cube = np.array(st["objects"]["wooden_cube"]["position"])
                pred = conn.learned_path
                if pred is None or pred["n_demos"] != N_DEMOS + it - 1:
                    raise RuntimeError(f"iteration {it}: the prediction has {pred and pred['n_demos']} demos")
                goal = box_cube + [0.0, 0.0, ABOVE_M]
                s = reach(conn, goal, np.zeros(3), 2.0, compliance=COMPLIANCE)
                rec = record_of(client, s["id"])
                ex = demonstration_of(rec)
                mu = np.asarray(pred["mean"])
                f_h, m_h = hand_wrench(rec, ex)
                info = s.get("mode_info") or {}
                rows.append(
                    {
                        "iteration": it,
                        "rms_m": float(np.sqrt(np.mean(np.sum((mu - ex.X[:, :3]) ** 2, axis=1)))),
                        "roughness_m2": float(np.sum(np.diff(mu, n=2, axis=0) ** 2)),
                        "f_h_N": f_h,
                        "m_h_Nm": m_h,
                        "I": info.get("information_gain"),
                        "aggregated": info.get("aggregate"),
                        "pred": mu,
                        "exec": ex.X[:, :3].copy(),
                        "goal": goal,
                        "stiffness": np.asarray(pred["stiffness_N_per_m"]),
                    }
                )
        client.delete_session(sid)
    print(f"demonstrations: {N_DEMOS}, leave-one-out gains {min(loo):.3g} .. {max(loo):.3g} nats; I_0 = {I0:.3g}")
    print("iteration | RMS(pred − exec) m | roughness Σ‖Δ²μ‖² m² | mean |f_h| N | mean |m_h| N·m | I nats | I > I_0")
    for r in rows:
        gain = r["I"]
        print(
            f"{r['iteration']:9d} | {r['rms_m']:18.4f} | {r['roughness_m2']:22.3e} | {r['f_h_N']:12.2f} | "
            f"{r['m_h_Nm']:14.3f} | {gain:6.3g} | {gain is not None and gain > I0}"
        )
    if not args.no_plots:
        plot(demos, rows, I0, loo, cube)


def plot(demos: list[Demonstration], rows: list[dict[str, Any]], I0: float, loo: list[float], cube: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 4))
    for d in demos:
        ax[0].plot(d.X[:, 1], d.X[:, 2], color="0.5", lw=0.8)
        ax[1].plot(d.X[:, 0], d.X[:, 2], color="0.5", lw=0.8)
    for a, (i, name) in zip(ax, ((1, "y"), (0, "x")), strict=True):
        a.plot(cube[i], cube[2], "s", color="#c9a", ms=8, label="cube")
        a.set_xlabel(f"{name} (m)")
        a.set_ylabel("z (m)")
        a.legend()
    fig.suptitle(f"Fig. 3 analogue: {len(demos)} biased demonstrations (handle positions)")
    fig.tight_layout()
    fig.savefig(DOCS / "learned_fig3.png", dpi=110)

    fig, ax = plt.subplots(1, 3, figsize=(12, 4), sharey=True)
    for a, k in zip(ax, (1, 3, 5), strict=True):
        r = rows[k - 1]
        a.plot(r["pred"][:, 1], r["pred"][:, 2], color="tab:blue", label="predicted mean")
        a.plot(r["exec"][:, 1], r["exec"][:, 2], color="tab:red", label="executed")
        a.plot(r["goal"][1], r["goal"][2], "k*", label="operator's goal")
        a.set_title(f"iteration {k}")
        a.set_xlabel("y (m)")
    ax[0].set_ylabel("z (m)")
    ax[0].legend()
    fig.suptitle("Fig. 4 analogue: prediction and execution (the cube on the 16 cm box)")
    fig.tight_layout()
    fig.savefig(DOCS / "learned_fig4.png", dpi=110)

    it = [r["iteration"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(8, 3.5))
    ax[0].bar(it, [r["f_h_N"] for r in rows], color="tab:orange")
    ax[0].set_ylabel("mean |f_h| (N)")
    ax[1].bar(it, [r["m_h_Nm"] for r in rows], color="tab:purple")
    ax[1].set_ylabel("mean |m_h| (N·m)")
    for a in ax:
        a.set_xlabel("iteration")
    fig.suptitle("Fig. 5 analogue: the operator's mean force and torque per iteration")
    fig.tight_layout()
    fig.savefig(DOCS / "learned_fig5.png", dpi=110)

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.semilogy(it, [r["I"] for r in rows], "o-", label="I (eq. 16)")
    ax.axhline(I0, color="k", ls="--", label="I_0 (max leave-one-out gain)")
    ax.set_xlabel("iteration")
    ax.set_ylabel("information gain (nats)")
    ax.legend()
    fig.suptitle("Fig. 6 analogue: information gain per iteration")
    fig.tight_layout()
    fig.savefig(DOCS / "learned_fig6.png", dpi=110)


if __name__ == "__main__":
    main()
