"""Seed 004's experiments (§4.1-4.3, Fig. 4-7, 9-12) scripted over the websocket API: mode ``coaching``.

The console runs headless in this process (``server.harness.serve_in_thread``), lockstep, the
default scene, one store per experiment (mode coaching fits every taught path of the scene it
finds); every operator is virtual and acts through the API only (``hand_pose``, ``tune``,
``mode``, ``mode_substate``, ``trial_start``/``trial_stop``); what is plotted comes from
``state.mode_state`` and the ``coaching_path`` messages. The cell has one arm where the seed's
§4.3 had two: the path is the gripper's (the handle's), single arm.

1. **§4.1, Fig. 4: the path, then its speed.** A curved path from the home pose over the bin's rim
   to a drop pose above the bin is taught compliant (a trial tagged ``taught_path``, the
   assistance off: τ = 0), slowly, in 6 s. Then, in the ``teach_speed`` sub-state (eq. 29: k_x =
   500, k_y = k_z = 2,000 N/m, K_q = 5 N·m/rad, the paper's 200 N·m/rad scaled to the master's
   3 N·m), the operator runs the hand along the path with its own speed profile: slow out of the
   start, three times its mean rate in the middle, slow into the drop pose, 3 s in all. ν(s) is
   learned at the cycle's end within [0.2, 5] and compared with the operator's own (the taught
   rate over the operator's, sample by sample).
2. **§4.2, Fig. 5-7: coaching.** A transport path from one demonstration (Σ = 0: k_init at
   k_o/ε = 2,000 N/m), ζ_min = 0.4, ζ_max = 0.8, v₀ = 0.07 m/s, d = 0.02 m. In the next cycle the
   operator follows the path at its speed, slows down 40 % of the way along and re-teaches a
   detour 6 cm up over 2 s, then rejoins the path.
3. **§4.3, Fig. 9-12: cooperation.** A precise drop path from one demonstration plus 8
   cooperative cycles with ζ = 0.4 (initial gains 100 N/m and 0.8 N·m/rad, the paper's 80 scaled
   as above; v₀ = 0.1 m/s): a compliant operator (each 10 ms the hand yields 30 % of the
   handle's displacement from it) who wants each cycle 7 % faster and wobbles across the path
   less each cycle. Then the bin moves 10 cm along y (``reset {bin_offset_m: [0, 0.1]}``, the
   large L-shape taken off the table to make room), the drop pose with it, and ζ = 0.9: six more
   cycles to the new pose.

Writes ``docs/coaching_fig4.png``, ``docs/coaching_fig6.png``, ``docs/coaching_fig7.png``,
``docs/coaching_fig11.png`` and prints the tables ``docs/coaching.md`` puts beside the paper's.

    .venv/bin/python examples/coaching_experiments.py        # about 2 minutes
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from control.min_jerk import min_jerk  # noqa: E402
from server.client import ConsoleClient, ConsoleConnection  # noqa: E402
from server.harness import serve_in_thread  # noqa: E402
from server.sessions import SessionManager  # noqa: E402

OFF = {"assist_constraints": False, "assist_guidance": False, "assist_mode_cue": False}
ON = {k: True for k in OFF}
STEP = 10  # ticks per hand update (10 ms)
COMPLIANCE = 0.3  # a compliant hand yields this fraction of the handle's displacement each 10 ms
LN_S_MIN = np.log(100.0)  # the phase runs from 1 to s_min = 0.01 (α_s = ln 100)
BIN_MOVE = (0.0, 0.10)  # §4.3: the bin moved 10 cm along y (reset {bin_offset_m}), toward the objects:
#: the large L-shape, 14 cm from the moved bin, leaves the cell (the reset refuses a bin that close)
BIN_OBJECTS = ("cardboard_container", "wooden_cube", "l_shape_small")


def curve(p0: np.ndarray, p1: np.ndarray, bulge: np.ndarray, n: int) -> np.ndarray:
    """A smooth path (n, 3) from p0 to p1 (minimum-jerk in the sample index) bulging by ``bulge``."""
    s = np.array([min_jerk(float(x)) for x in np.linspace(0.0, 1.0, n)])
    return p0 + (p1 - p0) * s[:, None] + np.sin(np.pi * s)[:, None] * bulge


def teach(conn: ConsoleConnection, path: np.ndarray, wxyz: list[float], seconds: float) -> None:
    """A taught path: a trial tagged ``taught_path``, the assistance off, the hand along ``path``
    at a constant rate of samples."""
    conn.tune(OFF)
    n_before = len(conn.trials)
    conn.send({"type": "trial_start", "task": "cube", "tags": ["taught_path"]})
    conn.step(20)
    steps = int(seconds * 1000 / STEP)
    for k in range(steps):
        conn.hand_pose(path[min(len(path) - 1, int((k + 1) / steps * (len(path) - 1)))].tolist(), wxyz)
        conn.step(STEP)
    conn.step(500)
    conn.trial_stop()
    for _ in range(100):
        if len(conn.trials) > n_before:
            break
        conn.step(10)
    conn.tune(ON)


def run_cycle(
    conn: ConsoleConnection, hand_of: Any, wxyz: list[float], max_s: float = 30.0
) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """One cycle: ``hand_of(k, state)`` gives the hand each 10 ms until the cycle ends (the path's
    version goes up); returns the states while it ran and the new ``coaching_path``."""
    st = conn.step(1)
    version = st["mode_state"]["path_version"]
    rows = []
    started = False
    for k in range(int(max_s * 1000 / STEP)):
        conn.hand_pose(np.asarray(hand_of(k, st)).tolist(), wxyz)
        st = conn.step(STEP)
        ms = st["mode_state"]
        if ms.get("path_version") not in (None, version):
            break
        if ms.get("cycle_state") == "running":
            rows.append(st)
            started = True
        elif started:  # the cycle has ended: its learned table follows at the next slow tick
            continue
    for _ in range(20):
        conn.step(STEP)
        path = conn.coaching_path
        if path is not None and path["path_version"] != version:
            return rows, path
    return rows, conn.coaching_path


def along(path: np.ndarray, progress: np.ndarray) -> Any:
    """A hand that follows ``path`` at its own ``progress`` (the fraction of its samples, per 10 ms)."""
    u = np.linspace(0.0, 1.0, len(path))

    def hand(k: int, _st: dict[str, Any]) -> np.ndarray:
        x = float(progress[min(k, len(progress) - 1)])
        return np.stack([np.interp(x, u, path[:, j]) for j in range(3)])

    return hand


def compliant(plan: Any, yield_: float = COMPLIANCE) -> Any:
    """A compliant hand: it moves toward its own plan and yields to the handle's pull."""
    state: dict[str, Any] = {"hand": None}

    def hand(k: int, st: dict[str, Any]) -> np.ndarray:
        target = np.asarray(plan(k, st))
        m = np.asarray(st["master"]["position"])
        h = target if state["hand"] is None else np.asarray(state["hand"])
        h = h + 0.2 * (target - h) + yield_ * (m - h)
        state["hand"] = h
        return h

    return hand


def speed_profile(total_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The §4.1 operator: its progress (fraction of the path's samples) per 10 ms and its rate
    relative to the mean, slow at both ends and 3× in the middle."""
    x = np.linspace(0.0, 1.0, total_steps)
    w = 0.6 + 2.4 * np.exp(-(((x - 0.5) / 0.2) ** 2))
    prog = np.cumsum(w)
    return np.clip(prog / prog[-1], 0.0, 1.0), w / w.mean()


def exp_41(conn: ConsoleConnection, home: np.ndarray, wxyz: list[float], bin_c: np.ndarray) -> dict[str, Any]:
    drop = np.array([bin_c[0], bin_c[1] + 0.05, 0.33])
    path = curve(home, drop, np.array([0.08, 0.0, 0.08]), 600)
    teach(conn, path, wxyz, 6.0)
    conn.reset(seed=0)
    conn.step(20)
    conn.mode("coaching")
    conn.step(100)
    conn.send({"type": "mode_substate", "substate": "teach_speed"})
    conn.step(5)
    taught = conn.coaching_path
    prog, rate = speed_profile(300)  # 3 s for the 6 s path
    rows, learned = run_cycle(conn, along(path, prog), wxyz)
    return {"path": path, "taught": taught, "learned": learned, "rows": rows, "prog": prog, "rate": rate}


def exp_42(conn: ConsoleConnection, home: np.ndarray, wxyz: list[float]) -> dict[str, Any]:
    path = curve(home, home + np.array([0.25, 0.10, -0.06]), np.array([0.0, 0.05, 0.0]), 200)
    teach(conn, path, wxyz, 2.0)
    conn.tune({"coaching_k_init_N_per_m": 2000.0, "coaching_zeta_min": 0.4, "coaching_zeta_max": 0.8,
               "coaching_v0_m_per_s": 0.07, "coaching_d_m": 0.02})  # fmt: skip
    conn.reset(seed=0)
    conn.step(20)
    conn.mode("coaching")
    conn.step(100)
    original = conn.coaching_path
    up = path[80] + np.array([0.0, 0.0, 0.06])
    hand_path = np.concatenate(
        [path[:80], np.linspace(path[80], up, 100), np.linspace(up, path[95], 100), path[95:]]
    )  # at the taught speed, then 2 s slowly up and back, then on
    rows, learned = run_cycle(conn, lambda k, st: hand_path[min(k, len(hand_path) - 1)], wxyz)
    return {"original": original, "learned": learned, "rows": rows, "hand": hand_path}


def exp_43(conn: ConsoleConnection, home: np.ndarray, wxyz: list[float], bin_c: np.ndarray) -> dict[str, Any]:
    drop = np.array([bin_c[0] + 0.02, bin_c[1] + 0.08, 0.36])
    bulge = np.array([0.06, 0.0, 0.06])
    path = curve(home, drop, bulge, 400)
    teach(conn, path, wxyz, 4.0)
    conn.tune({"coaching_k_init_N_per_m": 100.0, "coaching_k_q_init_Nm_per_rad": 0.8, "coaching_zeta": 0.4,
               "coaching_v0_m_per_s": 0.1})  # fmt: skip
    conn.reset(seed=0)
    conn.step(20)
    conn.mode("coaching")
    conn.step(100)
    rng = np.random.default_rng(4)
    cycles = []
    goal_path = path
    u = np.linspace(0.0, 1.0, len(path))
    for c in range(14):
        if c == 8:  # the bin moves 10 cm along y, the drop pose with it; the operator teaches it with ζ = 0.9
            conn.reset(seed=0, objects=BIN_OBJECTS, bin_offset_m=BIN_MOVE)
            conn.step(200)
            goal_path = curve(home, drop + np.array([*BIN_MOVE, 0.0]), bulge, len(path))
            conn.tune({"coaching_zeta": 0.9})
        seconds = 4.0 * 0.93 ** min(c, 8)  # a little faster each cycle
        wobble = 0.004 * (0.7 ** (c % 8)) * rng.standard_normal(3)
        n = int(seconds * 1000 / STEP)
        pts = goal_path + np.sin(np.pi * u)[:, None] * wobble

        def plan(k: int, _st: dict[str, Any], pts: np.ndarray = pts, n: int = n) -> np.ndarray:
            x = min(1.0, (k + 1) / n)
            return np.stack([np.interp(x, u, pts[:, j]) for j in range(3)])

        rows, path_msg = run_cycle(conn, compliant(plan), wxyz)
        cycles.append({"rows": rows, "path": path_msg, "seconds": seconds})
        last = np.asarray(rows[-1]["hand"]["position"]) if rows else home
        for p in np.linspace(last, home, 100):  # back to the start (no cue outside a cycle)
            conn.hand_pose(p.tolist(), wxyz)
            conn.step(STEP)
        conn.step(200)
    return {"cycles": cycles, "path": path}


def main() -> None:
    out: dict[str, Any] = {}
    for name in ("41", "42", "43"):  # each in its own store: mode coaching fits every taught path it finds
        with tempfile.TemporaryDirectory() as tmp, serve_in_thread(SessionManager(data_dir=Path(tmp))) as url:
            client = ConsoleClient(url, timeout=120.0)
            sid = client.create_session(clock="lockstep", seed=0)
            with client.connect(sid) as conn:
                conn.take_control()
                st = conn.step(20)
                home, wxyz = np.array(st["hand"]["position"]), st["hand"]["wxyz"]
                bin_c = np.array(conn.regions["bin"]["center_m"]) if conn.regions else np.array([0.4, -0.58, 0.1])
                if name == "41":
                    out[name] = exp_41(conn, home, wxyz, bin_c)
                elif name == "42":
                    out[name] = exp_42(conn, home, wxyz)
                else:
                    out[name] = exp_43(conn, home, wxyz, bin_c)
            client.delete_session(sid)
    report(out)


def _tau_frac(s: np.ndarray) -> np.ndarray:
    """The nominal time as a fraction of τ at the phases ``s``."""
    return np.log(1.0 / np.maximum(s, 1e-12)) / LN_S_MIN


def report(out: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    docs = ROOT / "docs"
    # ---------------------------------------------------------------- §4.1
    e = out["41"]
    rows = e["rows"]
    s = np.array([r["mode_state"]["s"] for r in rows])
    nu = np.array([r["mode_state"]["nu"] for r in rows])
    pts = np.array(e["taught"]["points"])
    err = np.array([np.min(np.linalg.norm(pts - np.asarray(r["master"]["position"]), axis=1)) for r in rows])
    learned_nu = np.array(e["learned"]["nu"])
    x_learned = np.linspace(0.0, 1.0, len(learned_nu))
    # the operator's own ν at each fraction of the path: the taught rate (uniform: 1/6 s) over its rate
    op_x = np.linspace(0.0, 1.0, len(e["rate"]))
    op_nu = (1.0 / 6.0) / (e["rate"] / 3.0)
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(_tau_frac(s), nu, label="ν while the speed is taught (eq. 27)")
    ax[0].plot(x_learned, learned_nu, "--", label="ν(s) learned (eq. 10, 28)")
    ax[0].plot(np.interp(op_x, np.linspace(0, 1, len(e["prog"])), e["prog"]), op_nu, ":", label="the operator's")
    ax[0].axhline(1.0, color="grey", lw=0.5)
    ax[0].set_xlabel("t'/τ (the path's nominal time)")
    ax[0].set_ylabel("ν (< 1: faster than taught)")
    ax[0].legend(fontsize=7)
    ax[0].set_title("§4.1 / Fig. 4: speed scale")
    ax[1].plot(np.arange(len(err)) * STEP / 1000.0, err * 1000.0)
    ax[1].set_xlabel("t (s)")
    ax[1].set_ylabel("handle off the path (mm)")
    ax[1].set_title("error across the path while the speed is taught")
    fig.tight_layout()
    fig.savefig(docs / "coaching_fig4.png", dpi=110)
    print(
        f"§4.1: taught in 6.0 s (nominal τ = {e['taught']['duration_s']:.2f} s); speed taught in "
        f"{len(rows) * STEP / 1000.0:.2f} s; ν learned in [{learned_nu.min():.2f}, {learned_nu.max():.2f}] "
        f"(the operator's {op_nu.min():.2f} to {op_nu.max():.2f}); off the path max {1000 * err.max():.1f} mm, "
        f"RMS {1000 * float(np.sqrt(np.mean(err**2))):.1f} mm"
    )
    # ---------------------------------------------------------------- §4.2
    e = out["42"]
    rows = e["rows"]
    t = np.arange(len(rows)) * STEP / 1000.0
    ms = [r["mode_state"] for r in rows]
    kpy = np.array([m["k_perp"][0] for m in ms])
    kpz = np.array([m["k_perp"][1] for m in ms])
    kx = np.array([m["k_x"] for m in ms])
    zeta = np.array([m["zeta"] for m in ms])
    v = np.array([m["v"] for m in ms])
    coach = zeta > 0.4 + 1e-9
    fig, ax = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    ax[0].plot(t, v)
    ax[0].axhline(0.07, color="grey", ls=":", lw=0.8)
    ax[0].set_ylabel("v (m/s)")
    ax[1].plot(t, kx, label="k_∥ (k_x)")
    ax[1].plot(t, kpy, label="k_⊥n")
    ax[1].plot(t, kpz, label="k_⊥b")
    ax[1].set_ylabel("gains (N/m)")
    ax[1].legend(fontsize=8)
    ax[2].plot(t, zeta)
    ax[2].set_ylabel("ζ")
    ax[2].set_xlabel("t (s)")
    for a in ax:
        a.fill_between(t, 0, 1, where=coach, color="orange", alpha=0.2, transform=a.get_xaxis_transform())
    ax[0].set_title("§4.2 / Fig. 6: speed, gains in the path frame and ζ while coaching (shaded)")
    fig.tight_layout()
    fig.savefig(docs / "coaching_fig6.png", dpi=110)
    a_ = np.array(e["original"]["points"])
    b_ = np.array(e["learned"]["points"])
    zone = np.array(e["learned"]["zone"])
    dense = np.concatenate([np.linspace(a_[i], a_[i + 1], 10, endpoint=False) for i in range(len(a_) - 1)] + [a_[-1:]])
    dist = np.linalg.norm(b_[:, None, :] - dense[None, :, :], axis=2).min(axis=1)
    far = np.ones(len(zone), bool)
    idx = np.flatnonzero(zone)
    if len(idx):
        far[max(0, idx[0] - 20) : idx[-1] + 20] = False
    # eq. 19 checked: at each path sample, original + ζ (handle − original), the handle (without its
    # error along the path, as the mode samples it) and ζ taken at that sample's phase
    tn = _tau_frac(np.array([m["s"] for m in ms]))
    grid = np.linspace(0.0, 1.0, len(a_))
    order = np.argsort(tn, kind="stable")
    sampled = np.array([m["p_sample"] for m in ms])  # what the mode learns from
    demo = np.stack([np.interp(grid, tn[order], sampled[order, j]) for j in range(3)], 1)
    z_at = np.interp(grid, tn[order], zeta[order])
    at_max = z_at >= 0.8 - 1e-6
    resid = np.linalg.norm(b_ - (a_ + 0.8 * (demo - a_)), axis=1)
    fig = plt.figure(figsize=(6.5, 5))
    ax3 = fig.add_subplot(projection="3d")
    ax3.plot(*a_.T, "r-", label="original")
    ax3.plot(*e["hand"].T, "b-", label="demonstrated (the hand)")
    ax3.plot(*b_.T, "k:", lw=2, label="learned")
    ax3.legend(fontsize=8)
    ax3.set_title("§4.2 / Fig. 7: original, demonstrated and learned paths")
    fig.tight_layout()
    fig.savefig(docs / "coaching_fig7.png", dpi=110)
    print(
        f"§4.2: coached on {int(zone.sum())} of {len(zone)} path samples; ζ {zeta[0]:.2f} → {zeta.max():.2f} → "
        f"{zeta[-1]:.2f}; the detour learned up to {1000 * dist.max():.1f} mm off the original (the hand went 60 mm); "
        f"outside the zone the path moved at most {1000 * dist[far].max():.2f} mm; where ζ = ζ_max the learned path "
        f"is original + 0.8 (handle − original) within {1000 * resid[at_max].max() if at_max.any() else np.nan:.2f} mm "
        f"(median {1000 * float(np.median(resid[at_max])) if at_max.any() else np.nan:.2f} mm, {int(at_max.sum())} "
        f"samples); k_∥ {kx.min():.0f}-{kx.max():.0f} N/m; k_⊥ {min(kpy.min(), kpz.min()):.0f}-"
        f"{max(kpy.max(), kpz.max()):.0f} N/m"
    )
    # ---------------------------------------------------------------- §4.3
    e = out["43"]
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    print(
        "§4.3: cycle, duration (s), peak reference speed (m/s), the softer k_⊥ at 10 / 50 / 90 % of the path (N/m); "
        "after the cycle: the learned path's k_⊥ at ρ = 1 at 90 % (N/m, eq. 24: Σ alone) and its end's y (m)"
    )
    for c, cyc in enumerate(e["cycles"]):
        rows = cyc["rows"]
        if not rows:
            continue
        ms = [r["mode_state"] for r in rows]
        x = _tau_frac(np.array([m["s"] for m in ms]))
        kp = np.array([min(m["k_perp"]) for m in ms])
        vv = np.array([m["v"] for m in ms])
        if c in (3, 5, 7, 8, 9, 11, 13):
            ax[0].plot(x, kp, label=f"cycle {c + 1}")
            ax[1].plot(x, vv, label=f"cycle {c + 1}")
        at = [float(np.interp(q, x, kp)) for q in (0.1, 0.5, 0.9)]
        learned = cyc["path"]
        tail = ""
        if learned is not None:
            k_sigma = np.min(np.asarray(learned["k_perp_N_per_m"]), axis=1)
            tail = f"  {k_sigma[int(0.9 * (len(k_sigma) - 1))]:6.0f}  {learned['points'][-1][1]:.3f}"
        print(
            f"  {c + 1:2d}  {len(rows) * STEP / 1000.0:5.2f}  {vv.max():.3f}  "
            + " / ".join(f"{k:6.0f}" for k in at)
            + tail
        )
    ax[0].set_ylabel("k_⊥ (N/m), the softer")
    ax[1].set_ylabel("v (m/s)")
    ax[1].set_xlabel("t'/τ (the path's nominal time)")
    ax[0].legend(fontsize=7, ncol=4)
    ax[0].set_title("§4.3 / Fig. 11-12: gains and speed over cycles (the bin moves 10 cm after cycle 8)")
    fig.tight_layout()
    fig.savefig(docs / "coaching_fig11.png", dpi=110)


if __name__ == "__main__":
    main()
