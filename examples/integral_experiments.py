"""Seed 000's two experiments (§IV-A, §IV-B; Fig. 7 and Fig. 8) scripted over the websocket API.

Mode ``integral`` (planning-based shared control with integral haptic cues): the operator reshapes
the future part of the planned approach trajectory with the master handle's displacement
(``λ = K_λ y_M``: world x → λ₁, y → λ₂, z → λ₃), moves along it by turning the handle about world z
(``λ_u``), and feels the autonomous corrector's modifications as the cue ``f`` (PSPM spring on the
λ axes). The console runs headless in this process (``server.harness.serve_in_thread``), lockstep,
seed 0, the default scene, the object the session selects (the nearest one, the wooden cube).

Experiment 1 (Fig. 7): three phases, each one command alone until a limit is reached (the plan's
H or the cue rises): +λ₂ (the pre-grasp pose orbits the cube toward +y), then −λ₁ (back toward the
robot), then +λ₃ (roll about the line of sight); the operator holds the handle (``hand_pose``: a
firm grip, 300 N/m from the hand to the handle) 8 cm off its rest point, keeps pushing 1.5 s after
the limit, lets go (the corrector alone for 2.5 s) and moves forward along the trajectory (λ_u)
between the phases. Default gains.

Experiment 2 (Fig. 8): a "random" modification λ₁, + λ₂ 1 s later, + λ₃ 1 s later, until a joint
limit; the operator's arm then gives way to the cue on x and y (``YIELD_N_PER_M``: her hand moves
by f/40 N/m), so the cue drives the handle back along λ (most visibly λ₁); she tries once more
along λ₁ (repulsed again), lets go, and turns the handle until the gripper reaches the final
(pre-grasp) pose. The cue gain is tuned up (``integral_k_tau_N`` = 400, default 100) so that the
push-back beats the operator's push, as in the paper's description.

Findings (seed 0; the numbers the script prints): the cues start within one record (≤ 0.1 s) of
the plan's H becoming > 0, never while the whole plan is clear, and while the gripper's own H is
0; the corrector clears the plan's H within ~2.5 s once the hand lets go. From the home pose the
first constraint met is q5's band (wrist, 100° of 120°); +λ₂ alone reaches it only when the
pre-grasp pose has orbited about 95° (to the table top, z ≈ 0; the cost has no table term, as in
the paper), so experiment 1's plan ends below the table (it is never travelled there: u ≤ 0.4).
The largest cue is on the roll axis (f₃) in every phase: one k_τ for m/s and rad/s while
K_λ₃ = 5 K_λ₁.

Recorded per step (every ``STEP_TICKS`` ms of simulated time): t, λ (3), λ_u, f (3), H_JL and H_S at
the current q (state ``H_terms``) and their maxima along the plan (the latest ``plan`` message's
per-sample ``H_terms``), u. Writes ``docs/integral_experiment1.png`` and
``docs/integral_experiment2.png`` (panels as the paper's: (a) λ and λ_u, (b) the cues f_i, (c) H_JL
and H_S) and prints a summary: max |f|, when the cues activated relative to the plan's H > 0,
whether the gripper's own H stayed 0 while warned, and whether the corrector reduced H.

    .venv/bin/python examples/integral_experiments.py            # both experiments (~40 s)
    .venv/bin/python examples/integral_experiments.py --only 2   # one of them
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from control.rotations import exp_so3, matrix_to_quat, quat_to_matrix  # noqa: E402
from server.client import ConsoleClient, ConsoleConnection  # noqa: E402

STEP_TICKS = 50  # one record every 50 ms of simulated time
H_TRIGGER = 0.03  # "a limit is reached": the plan's max H above this ...
F_TRIGGER_N = 1.5  # ... or a cue above this (N)
F_ACTIVE_N = 0.05  # a cue counts as active above this (N)
PUSH_M = 0.08  # the hand's displacement for one λ command (m): λ₁,₂ ≈ 0.06 m/s, λ₃ ≈ 0.3 rad/s
TURN_RAD = 0.36  # the hand's turn about world z to move along the trajectory: λ_u ≈ 0.27
YIELD_N_PER_M = 40.0  # experiment 2: the operator's arm gives way to the cue (x, y)
K_TAU_EXP2_N = 400.0  # experiment 2: cue gain k_τ (default 100 N per m/s of λ)


@dataclass
class Record:
    """One row per step (SI units as in docs/protocol.md)."""

    t: float
    lam: list[float]
    lam_u: float
    f: list[float]
    H_JL: float  # at the current q
    H_S: float
    H_JL_plan: float  # max along the future trajectory (latest plan message)
    H_S_plan: float
    u: float
    y_M: list[float]  # handle displacement from its rest point (m, world)
    p_s: list[float]  # gripper position (m, world)
    final_z: float  # height of the plan's final pose above the table top (z = 0), m


@dataclass
class Operator:
    """A scripted operator on one websocket connection (lockstep): commands, steps and the log.

    The hand holds the handle (``hand_pose``, 300 N/m from hand to handle) displaced by ``d`` from
    rest and turned by ``turn`` about world z. With ``yield_N_per_m`` set, the operator gives way to
    the cue on the x and y axes (her hand moves by ``f/yield`` along them: a compliant arm), which
    is how the cue drives the handle back along λ₁, λ₂ (seed 000 §IV-B); the z axis (λ₃, the roll,
    5× the gain of λ₁, λ₂) stays firmly held.
    """

    conn: ConsoleConnection
    rows: list[Record] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)
    pushes: list[tuple[float, float, str]] = field(default_factory=list)  # (start, end, what)
    releases: list[tuple[float, float, str]] = field(default_factory=list)
    plan: dict[str, Any] | None = None
    plans_seen: int = 0
    d: np.ndarray = field(default_factory=lambda: np.zeros(3))
    turn: float = 0.0
    yield_N_per_m: float | None = None

    def __post_init__(self) -> None:
        st = self.conn.step(1)
        self.p_rest = np.array(st["master"]["position"])  # the mode's rest point (set at the mode start)
        self.R_rest = quat_to_matrix(np.array(st["hand"]["wxyz"]))
        self.h_rest = np.array(st["hand"]["position"])
        self._take(st)

    # --- commands --------------------------------------------------------------------
    def grip(self, d: tuple[float, float, float] = (0.0, 0.0, 0.0), turn_rad: float = 0.0) -> None:
        """Hold the handle displaced by ``d`` (m, world) from rest and turned by ``turn_rad`` about z."""
        self.d = np.array(d, dtype=float)
        self.turn = float(turn_rad)
        self._send_hand()

    def _send_hand(self) -> None:
        target = self.h_rest + self.d
        if self.yield_N_per_m is not None:
            f = np.array(self.last.f)
            target[:2] += f[:2] / self.yield_N_per_m
        R = exp_so3(np.array([0.0, 0.0, self.turn])) @ self.R_rest
        self.conn.hand_pose(target.tolist(), matrix_to_quat(R).tolist())

    def mark(self, what: str) -> None:
        self.events.append((self.t, what))

    # --- stepping ----------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.rows[-1].t

    @property
    def last(self) -> Record:
        return self.rows[-1]

    def _take(self, st: dict[str, Any]) -> None:
        while self.conn.plans:  # the client keeps the plan messages it received
            self.plan = self.conn.plans.popleft()
            self.plans_seen += 1
        ms = st["mode_state"]
        plan = self.plan
        self.rows.append(
            Record(
                t=float(st["t"]),
                lam=[float(x) for x in ms["lambda"]],
                lam_u=float(ms["lambda_u"]),
                f=[float(x) for x in ms["f"]],
                H_JL=float(st["H_terms"]["joint_limits"]),
                H_S=float(st["H_terms"]["singularity"]),
                H_JL_plan=float(max(plan["H_terms"]["joint_limits"])) if plan else 0.0,
                H_S_plan=float(max(plan["H_terms"]["singularity"])) if plan else 0.0,
                u=float(ms["u"]),
                y_M=(np.array(st["master"]["position"]) - self.p_rest).tolist(),
                p_s=list(st["slave"]["position"]),
                final_z=float(plan["final_pose"]["position"][2]) if plan else float("nan"),
            )
        )

    def run(self, seconds: float, until: Callable[[Record], bool] | None = None) -> bool:
        """Step for up to ``seconds`` of simulated time; True when ``until`` became true (stops there)."""
        end = self.t + seconds
        while self.t < end - 1e-9:
            self._take(self.conn.step(STEP_TICKS))
            if until is not None and until(self.last):
                return True
            if self.yield_N_per_m is not None:
                self._send_hand()
        return False

    def push(self, what: str, d: tuple[float, float, float], seconds: float, until=None, then_s: float = 0.0) -> bool:
        """Hold ``d`` until ``until`` (or ``seconds``), then ``then_s`` longer; logged as a push."""
        t0 = self.t
        self.mark(f"{what} on")
        self.grip(d)
        hit = self.run(seconds, until)
        if until is not None:
            self.mark(f"{what}: limit" if hit else f"{what}: no limit in {seconds:.0f} s")
        self.run(then_s)
        self.pushes.append((t0, self.t, what))
        return hit

    def release(self, seconds: float, what: str = "let go") -> None:
        """Hand back at rest (the corrector alone); logged as a release."""
        t0 = self.t
        self.mark(what)
        self.grip()
        self.run(seconds)
        self.releases.append((t0, self.t, what))

    def forward(self, u_target: float, seconds: float, turn_rad: float = TURN_RAD) -> None:
        """Turn the handle about z until ``u`` reaches ``u_target`` (or ``seconds``)."""
        self.mark("forward (λu)")
        self.grip(turn_rad=turn_rad)
        self.run(seconds, lambda r: r.u >= u_target)
        self.grip()
        self.run(1.0)


def limit_reached(r: Record) -> bool:
    """The operator's stop rule: the future cost or the cue rose."""
    return r.H_JL_plan + r.H_S_plan > H_TRIGGER or float(np.linalg.norm(r.f)) > F_TRIGGER_N


# --------------------------------------------------------------------------- the experiments


def experiment1(op: Operator) -> None:
    """Fig. 7: λ₂, then λ₁, then λ₃, each alone until a limit; forward motions (λ_u) in between.

    Directions: +λ₂ (the pre-grasp pose orbits toward +y), −λ₁ (back toward the robot: the plan
    nears a singularity, then q5's limit), +λ₃ (roll). Each push goes on 1.5 s after the limit.
    """
    op.run(1.0)
    phases = (("λ2", (0.0, PUSH_M, 0.0)), ("λ1", (-PUSH_M, 0.0, 0.0)), ("λ3", (0.0, 0.0, PUSH_M)))
    for i, (name, d) in enumerate(phases):
        op.push(name, d, 25.0, limit_reached, then_s=1.5)
        op.release(2.5, f"{name} off")
        if i < 2:
            op.forward(0.2 * (i + 1), 4.0)


def experiment2(op: Operator) -> None:
    """Fig. 8: λ₁, λ₂ then λ₃ until a joint limit, pushed back, one more try along λ₁, then to the end."""
    op.yield_N_per_m = YIELD_N_PER_M
    op.conn.tune({"integral_k_tau_N": K_TAU_EXP2_N})
    op.run(1.0)
    t0 = op.t
    op.mark("λ1 on")
    op.grip((0.06, 0.0, 0.0))
    op.run(1.0)
    op.mark("λ2 on")
    op.grip((0.06, 0.02, 0.0))
    op.run(1.0)
    op.mark("λ3 on")
    op.grip((0.06, 0.02, 0.015))
    hit = op.run(20.0, limit_reached)
    op.mark("joint limit" if hit else "no limit within 20 s")
    op.run(1.5)  # keeps pushing: the cue drives the handle back along λ
    op.mark("λ1 again")
    op.grip((0.09, 0.02, 0.015))
    op.run(1.0)
    op.pushes.append((t0, op.t, "λ1+λ2+λ3"))
    op.release(3.0)
    op.yield_N_per_m = None
    op.mark("to the final pose (λu)")
    op.grip(turn_rad=TURN_RAD)
    op.run(25.0, lambda r: r.u >= 1.0)
    op.grip()
    op.run(1.5)


# --------------------------------------------------------------------------- analysis and plots


def arrays(rows: list[Record]) -> dict[str, np.ndarray]:
    return {
        "t": np.array([r.t for r in rows]),
        "lam": np.array([r.lam for r in rows]),
        "lam_u": np.array([r.lam_u for r in rows]),
        "f": np.array([r.f for r in rows]),
        "H_now": np.array([r.H_JL + r.H_S for r in rows]),
        "H_JL": np.array([r.H_JL for r in rows]),
        "H_S": np.array([r.H_S for r in rows]),
        "H_JL_plan": np.array([r.H_JL_plan for r in rows]),
        "H_S_plan": np.array([r.H_S_plan for r in rows]),
        "u": np.array([r.u for r in rows]),
        "final_z": np.array([r.final_z for r in rows]),
    }


def summarize(name: str, op: Operator) -> dict[str, Any]:
    a = arrays(op.rows)
    t, f, lam = a["t"], a["f"], a["lam"]
    H_plan = a["H_JL_plan"] + a["H_S_plan"]
    active = np.linalg.norm(f, axis=1) > F_ACTIVE_N
    warned = H_plan > 0.0
    out: dict[str, Any] = {
        "name": name,
        "duration_s": float(t[-1] - t[0]),
        "max_abs_f_N": np.abs(f).max(axis=0).round(2).tolist(),
        "max_H_plan": float(H_plan.max()),
        "max_H_JL_plan": float(a["H_JL_plan"].max()),
        "max_H_S_plan": float(a["H_S_plan"].max()),
        "max_H_now": float(a["H_now"].max()),
        "u_end": float(a["u"][-1]),
        "plans": op.plans_seen,
        "min_final_z_m": float(np.nanmin(a["final_z"])),
        "first_H_plan_positive_s": float(t[np.argmax(warned)]) if warned.any() else None,
        "first_cue_s": float(t[np.argmax(active)]) if active.any() else None,
        "cue_without_H_steps": int(np.sum(active & ~warned)),  # a cue while the whole plan is clear
        "cue_steps": int(active.sum()),
        "H_now_while_cued_max": float(a["H_now"][active].max()) if active.any() else None,
    }
    pushes = []
    for t0, t1, what in op.pushes:
        m = (t > t0) & (t <= t1)
        axes = [i for i in range(3) if np.abs(lam[m, i]).max(initial=0.0) > 0.01]
        onset = t[m & active][0] if (m & active).any() else None
        Hon = t[m & warned][0] if (m & warned).any() else None
        against = {}
        for i in axes:
            cued = m & active
            if cued.any():
                # the cue against the command: −sign(λ_i) f_i (> 0 pushes the handle back)
                against[f"λ{i + 1}"] = float(np.max(-np.sign(lam[cued, i]) * f[cued, i]))
        pushback = {}
        if onset is not None:
            i_on = int(np.searchsorted(t, onset))
            after = m & (t >= onset)
            for i in axes:
                sgn = float(np.sign(lam[i_on - 1, i]))
                if sgn != 0.0:
                    # |λ_i| just before the cue and its smallest value after it (same sign kept)
                    pushback[f"λ{i + 1}"] = (abs(float(lam[i_on - 1, i])), float(np.min(sgn * lam[after, i])))
        pushes.append(
            {
                "what": what,
                "pushback": pushback,
                "H_plan_onset_s": Hon,
                "cue_onset_s": onset,
                "H_plan_peak": float(H_plan[m].max(initial=0.0)),
                "H_plan_at_end": float(H_plan[m][-1]) if m.any() else 0.0,
                "H_now_max": float(a["H_now"][m].max(initial=0.0)),
                "max_cue_against_push_N": against,
                "largest_cue_axis": f"f{int(np.argmax(np.abs(f[m]).max(axis=0))) + 1}" if m.any() else None,
            }
        )
    out["pushes"] = pushes
    releases = []
    for t0, t1, what in op.releases:
        i0 = int(np.searchsorted(t, t0))
        i1 = int(np.searchsorted(t, t1)) - 1
        releases.append((what, float(H_plan[i0]), float(H_plan[i1]), float(t[i1] - t[i0])))
    out["releases"] = releases
    return out


def plot(name: str, op: Operator, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = arrays(op.rows)
    t = a["t"]
    fig, ax = plt.subplots(3, 1, figsize=(10, 9), sharex=True, constrained_layout=True)
    colors = ("tab:blue", "tab:orange", "tab:green")
    for i in range(3):
        unit = "rad/s" if i == 2 else "m/s"
        ax[0].plot(t, a["lam"][:, i], color=colors[i], label=f"λ{i + 1} ({unit})")
    ax[0].set_ylabel("λ1, λ2 (m/s), λ3 (rad/s)")
    ax[0].set_title(f"(a) operator commands λ, λu and the trajectory parameter u — {title}")
    right = ax[0].twinx()
    right.plot(t, a["lam_u"], color="tab:red", label="λu (rad, right)")
    right.plot(t, a["u"], color="0.45", ls=":", label="u (right)")
    right.set_ylabel("λu (rad), u")
    lo, hi = ax[0].get_ylim()
    lo, hi = min(lo, -0.05), max(hi, 0.05)
    ax[0].set_ylim(lo, hi)
    right.set_ylim(1.05 * lo / hi if hi > 0 else -0.05, 1.05)  # zero on both axes at the same height
    h0, l0 = ax[0].get_legend_handles_labels()
    h1, l1 = right.get_legend_handles_labels()
    ax[0].legend(h0 + h1, l0 + l1, loc="upper left", ncol=5, fontsize=8)
    for i in range(3):
        ax[1].plot(t, a["f"][:, i], color=colors[i], label=f"f{i + 1}")
    ax[1].set_ylabel("cue f (N)")
    ax[1].set_title("(b) integral haptic cues f_i (PSPM input, λ axes)")
    ax[1].legend(loc="upper left", ncol=3, fontsize=8)
    ax[2].plot(t, a["H_JL_plan"], color="tab:purple", label="H_JL max along the plan")
    ax[2].plot(t, a["H_S_plan"], color="tab:brown", label="H_S max along the plan")
    ax[2].plot(t, a["H_JL"], color="tab:purple", ls="--", lw=1, label="H_JL(q) now")
    ax[2].plot(t, a["H_S"], color="tab:brown", ls="--", lw=1, label="H_S(q) now")
    ax[2].set_ylabel("cost H")
    ax[2].set_xlabel("t (s, simulated)")
    ax[2].set_title("(c) joint-limit and singularity costs: along the future trajectory and at the current q")
    ax[2].legend(loc="upper left", ncol=2, fontsize=8)
    for axis in ax:
        axis.grid(alpha=0.3)
        for te, _ in op.events:
            axis.axvline(te, color="0.75", lw=0.8)
    ymin = ax[2].get_ylim()[0]
    for te, what in op.events:  # the script's events, along the bottom of panel (c)
        ax[2].text(te, ymin, " " + what, rotation=90, va="bottom", ha="right", fontsize=7, color="0.35")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_experiment(url: str, number: int) -> dict[str, Any]:
    client = ConsoleClient(url, timeout=120.0)
    sid = client.create_session(clock="lockstep", seed=0, mode="integral")
    try:
        with client.connect(sid) as conn:
            conn.take_control()
            op = Operator(conn)
            t0 = time.perf_counter()
            (experiment1 if number == 1 else experiment2)(op)
            wall = time.perf_counter() - t0
            summary = summarize(f"experiment {number}", op)
            summary["wall_s"] = round(wall, 1)
            summary["object"] = conn.last_state["selected_object"] if conn.last_state else None
            if op.plan is not None and op.last.u >= 1.0:
                summary["final_pose_error_m"] = float(
                    np.linalg.norm(np.array(op.last.p_s) - np.array(op.plan["final_pose"]["position"]))
                )
            summary["events"] = [(round(te, 2), what) for te, what in op.events]
            path = ROOT / "docs" / f"integral_experiment{number}.png"
            title = "experiment 1 (seed 000 Fig. 7)" if number == 1 else "experiment 2 (seed 000 Fig. 8)"
            plot(summary["name"], op, path, title)
            summary["png"] = str(path.relative_to(ROOT))
            return summary
    finally:
        client.delete_session(sid)


def print_summary(s: dict[str, Any]) -> None:
    print(f"== {s['name']} ({s['duration_s']:.1f} s simulated, {s['wall_s']} s wall, object {s['object']})")
    print(f"   events: {s['events']}")
    print(f"   max |f| per axis: {s['max_abs_f_N']} N; plan messages received: {s['plans']}")
    print(
        f"   max H along the plan: {s['max_H_plan']:.4f} (JL {s['max_H_JL_plan']:.4f}, S {s['max_H_S_plan']:.4f});"
        f" max H at the current q: {s['max_H_now']:.4f} (while cued: {s['H_now_while_cued_max']})"
    )
    print(
        f"   first plan H > 0 at t = {s['first_H_plan_positive_s']:.2f} s, first cue > {F_ACTIVE_N} N at "
        f"t = {s['first_cue_s']:.2f} s; steps with a cue while H = 0 along the whole plan: "
        f"{s['cue_without_H_steps']} of {s['cue_steps']} cued steps"
    )
    for p in s["pushes"]:
        lag = (
            f"{p['cue_onset_s'] - p['H_plan_onset_s']:+.2f} s after H > 0"
            if p["cue_onset_s"] is not None and p["H_plan_onset_s"] is not None
            else "no cue"
        )
        against = ", ".join(f"{k}: {v:+.2f} N" for k, v in p["max_cue_against_push_N"].items())
        print(
            f"   push {p['what']}: cue {lag}; plan H peak {p['H_plan_peak']:.4f}, at the end of the push "
            f"{p['H_plan_at_end']:.4f}; H(q) now max {p['H_now_max']:.4f}; cue against the command (max) "
            f"{against or '-'}; largest cue {p['largest_cue_axis']}"
        )
        back = ", ".join(f"{k} {a:.3f} -> {b:.3f}" for k, (a, b) in p["pushback"].items())
        print(f"      |λ| before the cue -> smallest after it: {back or '-'}")
    for what, h0, h1, dt in s["releases"]:
        verdict = "reduced" if h1 < h0 else ("clear" if h0 == 0.0 else "NOT reduced")
        print(f"   {what} (corrector alone): plan H {h0:.4f} -> {h1:.2e} in {dt:.1f} s ({verdict})")
    print(f"   lowest final (pre-grasp) pose of the plan above the table: {s['min_final_z_m']:.3f} m")
    if "final_pose_error_m" in s:
        print(f"   u at the end {s['u_end']:.3f}; gripper to the plan's final pose: {s['final_pose_error_m']:.4f} m")
    print(f"   plot: {s['png']}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", type=int, choices=(1, 2), default=None, help="run one experiment")
    args = ap.parse_args()
    from server.harness import serve_in_thread
    from server.sessions import SessionManager

    numbers = (args.only,) if args.only else (1, 2)
    ok = True
    with tempfile.TemporaryDirectory() as tmp, serve_in_thread(SessionManager(data_dir=Path(tmp))) as url:
        for number in numbers:
            s = run_experiment(url, number)
            print_summary(s)
            cued = s["first_cue_s"] is not None and s["first_H_plan_positive_s"] is not None
            reduced = all(h1 < h0 or h0 == 0.0 for _, h0, h1, _ in s["releases"]) and any(
                h0 > 0.0 for _, h0, _, _ in s["releases"]
            )
            ok &= cued and s["first_cue_s"] >= s["first_H_plan_positive_s"] and reduced
    print("cues activated with H > 0 and the corrector reduced H:", "yes" if ok else "NO")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
