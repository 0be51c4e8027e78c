"""The virtual user study (study/): operator model, trial plan, statistics, plots, one real trial.

Statistics are checked against hand-worked values (a 4 × 3 repeated-measures ANOVA whose F is
exactly 78), a published Mauchly example (R package superb, ``MauchlySphericityTest``:
p = 0.5824) and Box's direct formula for the Greenhouse-Geisser epsilon.
"""

from __future__ import annotations

import math
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats as sps

from study import operator_model as om
from study import runner, stats
from study.errors import RegionsMissing
from study.plots import plot_metrics

# ----------------------------------------------------------------------------------------
# minimum jerk and Fitts
# ----------------------------------------------------------------------------------------


def test_min_jerk_boundary_conditions_and_peak() -> None:
    assert om.min_jerk(0.0) == 0.0 and om.min_jerk(1.0) == pytest.approx(1.0)
    assert om.min_jerk(-1.0) == 0.0 and om.min_jerk(2.0) == pytest.approx(1.0)  # clipped
    assert om.min_jerk(0.5) == pytest.approx(0.5)  # symmetric
    h = 1e-4
    for tau in (0.0, 1.0):  # zero velocity and acceleration at both ends
        assert om.min_jerk_rate(tau) == pytest.approx(0.0, abs=1e-12)
    acc0 = (om.min_jerk(2 * h) - 2 * om.min_jerk(h) + om.min_jerk(0.0)) / h**2
    assert abs(acc0) < 1e-2
    assert om.min_jerk_rate(0.5) == pytest.approx(1.875)  # peak velocity 1.875 D/T
    taus = np.linspace(0.0, 1.0, 2001)
    assert np.max([om.min_jerk_rate(t) for t in taus]) == pytest.approx(1.875)


def test_min_jerk_rate_is_the_derivative_and_minimises_jerk() -> None:
    h = 1e-6
    for tau in (0.1, 0.3, 0.5, 0.77):
        fd = (om.min_jerk(tau + h) - om.min_jerk(tau - h)) / (2 * h)
        assert om.min_jerk_rate(tau) == pytest.approx(fd, rel=1e-6)
    # jerk d³s/dτ³ = 60 − 360τ + 360τ² (checked by finite differences); ∫ jerk² dτ = 720, less than for
    # another profile with the same boundary conditions (the 7th-order "smootherstep")
    h3 = 1e-3
    for tau in (0.2, 0.5, 0.8):
        fd3 = (
            om.min_jerk(tau + 2 * h3)
            - 2 * om.min_jerk(tau + h3)
            + 2 * om.min_jerk(tau - h3)
            - om.min_jerk(tau - 2 * h3)
        ) / (2 * h3**3)
        assert fd3 == pytest.approx(60 - 360 * tau + 360 * tau**2, abs=1e-3)
    t = np.linspace(0.0, 1.0, 200001)
    j5 = 60 - 360 * t + 360 * t**2
    j7 = 840 * t - 5040 * t**2 + 8400 * t**3 - 4200 * t**4
    assert float(np.trapezoid(j5**2, t)) == pytest.approx(720.0, rel=1e-6)
    assert float(np.trapezoid(j5**2, t)) < float(np.trapezoid(j7**2, t))


def test_fitts_duration() -> None:
    assert om.fitts_duration(0.0, 0.02, 0.4, 0.3) == pytest.approx(0.4)
    assert om.fitts_duration(0.3, 0.02, 0.4, 0.3) == pytest.approx(0.4 + 0.3 * math.log2(16.0))
    assert om.fitts_duration(0.4, 0.02, 0.4, 0.3) > om.fitts_duration(0.2, 0.02, 0.4, 0.3)
    with pytest.raises(ValueError, match="width"):
        om.fitts_duration(0.1, 0.0, 0.4, 0.3)


# ----------------------------------------------------------------------------------------
# parameters and subjects
# ----------------------------------------------------------------------------------------


def test_operator_params_validate() -> None:
    om.OperatorParams()
    with pytest.raises(ValueError, match="compliance"):
        om.OperatorParams(compliance=1.5)
    with pytest.raises(ValueError, match="control_period_s"):
        om.OperatorParams(control_period_s=0.0)
    with pytest.raises(ValueError, match="finite"):
        om.OperatorParams(align_tol_m=float("nan"))
    om.OperatorParams(depth_bias_m=-0.02)  # the bias may be negative


def test_every_parameter_is_documented() -> None:
    from dataclasses import fields

    names = [f.name for f in fields(om.OperatorParams)]
    assert set(om.PARAM_DOCS) == set(names)
    assert set(om.SUBJECT_DISTRIBUTIONS) <= set(names)
    table = om.parameter_table()
    assert all(f"`{n}`" in table for n in names)
    assert table.count("\n") == len(names) + 2


def test_subjects_are_reproducible_and_differ() -> None:
    a, b = om.subjects(15, seed=3), om.subjects(15, seed=3)
    assert a == b
    assert len({p.depth_bias_m for p in a}) == 15
    assert om.subjects(15, seed=4) != a
    # subject i does not depend on how many subjects are drawn
    assert om.subjects(3, seed=3)[2] == a[2]


def test_subject_distributions_match_their_documentation() -> None:
    draws = [om.draw_subject(np.random.default_rng([7, i])) for i in range(1500)]
    for name, d in om.SUBJECT_DISTRIBUTIONS.items():
        x = np.array([getattr(p, name) for p in draws], dtype=float)
        assert np.all(x >= d.lo) and np.all(x <= d.hi), name
        if d.kind == "uniform":
            assert x.min() >= d.a and x.max() <= d.b, name
            assert np.mean(x) == pytest.approx((d.a + d.b) / 2, abs=0.03 * (d.b - d.a)), name
        elif d.kind == "loguniform":
            lx = np.log(x)
            assert np.mean(lx) == pytest.approx((math.log(d.a) + math.log(d.b)) / 2, abs=0.03), name
        else:
            inside = (x > d.lo) & (x < d.hi)  # clipping only trims the tails
            assert np.mean(x[inside]) == pytest.approx(d.a, abs=0.1 * d.b + 1e-12), name
            assert np.std(x) <= d.b * 1.05, name
        assert d.describe()
    # the depth bias is a few cm at most, with spread between subjects (seed 001 §4.1: a screen)
    bias = np.array([p.depth_bias_m for p in draws])
    assert 0.008 < np.std(bias) < 0.016


# ----------------------------------------------------------------------------------------
# what the operator sees: grasps
# ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def regions() -> dict[str, Any]:
    """The wire ``regions`` a console sends for the scene (what ``ConsoleConnection.regions`` holds)."""
    import scenes
    from server.cell import scene_regions

    return scene_regions(scenes.load("romans_cell"))


@pytest.fixture(scope="module")
def view(regions: dict[str, Any]) -> om.SceneView:
    return om.SceneView.from_scene("romans_cell", regions)


def test_scene_view_takes_the_bin_and_workspace_from_the_regions(view: om.SceneView, regions: dict[str, Any]) -> None:
    assert view.bin_center_m == pytest.approx((0.40, -0.58, 0.10))
    assert view.bin_half_m == pytest.approx((0.13, 0.13))
    assert view.workspace_center_m == tuple(regions["workspace"]["center_m"])
    assert view.workspace_half_m == tuple(regions["workspace"]["half_m"])
    moved = {**regions, "bin": {"center_m": [0.1, 0.2, 0.0], "half_m": [0.05, 0.06, 0.1]}}
    other = om.SceneView.from_scene("romans_cell", moved)
    assert other.bin_center_m == (0.1, 0.2, 0.0) and other.bin_half_m == (0.05, 0.06)
    assert other.parts == view.parts  # the shapes come from the scene
    with pytest.raises(RegionsMissing, match="regions"):
        om.SceneView.from_scene("romans_cell", None)


def test_scene_view_camera_and_axes(view: om.SceneView) -> None:
    assert view.camera_pos_m == pytest.approx((-0.55, -0.95, 0.95))
    v, l1, l2 = view.view_axes(np.array([0.55, 0.0, 0.02]))
    M = np.column_stack((v, l1, l2))
    np.testing.assert_allclose(M.T @ M, np.eye(3), atol=1e-12)
    assert v[2] < -0.4  # looking down at the table
    assert abs(l1[2]) < 1e-12  # l1 horizontal
    assert set(view.parts) == {"cardboard_container", "wooden_cube", "l_shape_small", "l_shape_large"}
    assert len(view.parts["l_shape_small"]) == 2


def _yaw(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_cube_has_two_grasps_at_the_centre(view: om.SceneView) -> None:
    p = np.array([0.5, 0.1, 0.0])
    opts = om.grasp_options(view, "wooden_cube", p, _yaw(20.0))
    assert len(opts) == 2
    for o in opts:
        np.testing.assert_allclose(o.point(o.s_pref)[:2], p[:2], atol=1e-9)
        assert o.centre[2] == pytest.approx(0.024)  # fingertips 4 mm above the table
        assert o.width_m == pytest.approx(0.04)
    assert abs(opts[0].normal @ opts[1].normal) < 1e-9
    # yaw error modulo 90°: a closing axis at 112° is 2° from the 110° face pair, one at 65° is 45° off both
    up = np.array([0.0, 0.0, 1.0])
    for theta, want in ((112.0, 2.0), (22.0, 2.0), (-70.0, 0.0), (65.0, 45.0)):
        th = math.radians(theta)
        R = om._top_down(np.eye(3), np.array([math.cos(th), math.sin(th), 0.0]))
        assert om._tilt(R) == pytest.approx(math.pi, abs=1e-9) or om._tilt(R) == pytest.approx(0.0, abs=1e-9)
        err = min(abs(om._yaw_error(R, o.normal, up)) for o in opts)
        assert math.degrees(err) == pytest.approx(want, abs=1e-6), theta


def test_long_box_and_l_shapes(view: om.SceneView) -> None:
    opts = om.grasp_options(view, "cardboard_container", np.array([0.5, 0.0, 0.0]), np.eye(3))
    assert len(opts) == 1  # 14 cm does not fit the 10 cm gripper
    o = opts[0]
    assert o.width_m == pytest.approx(0.04) and abs(o.normal[1]) == pytest.approx(1.0)
    assert o.s_max - o.s_min > 0.1  # anywhere along the 14 cm box
    for name in ("l_shape_small", "l_shape_large"):
        opts = om.grasp_options(view, name, np.array([0.6, 0.0, 0.0]), _yaw(30.0))
        assert {o.part for o in opts} == {f"{name}_a", f"{name}_b"}  # across either plate
        for o in opts:
            assert o.width_m < 0.03
            assert o.s_min > -0.07 + 0.012  # the corner (the other plate) is excluded
    # the heavy L is grasped on the plate nearest its centre of mass
    large = om.grasp_options(view, "l_shape_large", np.array([0.6, 0.0, 0.0]), np.eye(3))
    near = min(large, key=lambda o: float(np.linalg.norm(o.point(o.s_pref)[:2] - o.com[:2])))
    assert near.part == "l_shape_large_b"
    assert near.centre[2] == pytest.approx(0.09 - 0.035)


def test_dead_zone() -> None:
    np.testing.assert_allclose(om._dead_zone(np.array([0.001, 0.0, 0.0]), 0.002), 0.0)
    np.testing.assert_allclose(om._dead_zone(np.array([0.0, 0.005, 0.0]), 0.002), [0.0, 0.003, 0.0])


# ----------------------------------------------------------------------------------------
# statistics
# ----------------------------------------------------------------------------------------

#: 4 subjects × 3 conditions. By hand: grand mean 11/3; condition means 2, 3, 6;
#: SS_cond = 4·78/9, SS_subj = 42/9, SS_total = 366/9, SS_err = 12/9;
#: F = (312/9 / 2) / (12/9 / 6) = 78 with (2, 6) degrees of freedom.
Y_HAND = np.array([[1, 3, 5], [2, 2, 6], [3, 4, 7], [2, 3, 6]], dtype=float)

#: R package superb, ``MauchlySphericityTest`` example (5 subjects × 4 measures): p = 0.5824.
Y_SUPERB = np.array([[3, 6, 2, 2, 5], [4, 5, 4, 4, 3], [2, 7, 7, 8, 6], [6, 8, 4, 6, 5]], dtype=float).T


def test_rm_anova_matches_the_hand_computed_F() -> None:
    res = stats.rm_anova(Y_HAND, ["T", "SF", "SH"])
    assert res.F == pytest.approx(78.0, rel=1e-10)
    assert (res.df1, res.df2) == (2.0, 6.0)
    assert res.p == pytest.approx(float(sps.f.sf(78.0, 2, 6)), rel=1e-8)
    assert res.partial_eta2 == pytest.approx((312 / 9) / (312 / 9 + 12 / 9))
    # GG-corrected p uses ε-scaled dfs
    assert res.p_gg == pytest.approx(float(sps.f.sf(78.0, 2 * res.eps_gg, 6 * res.eps_gg)))


def _box_epsilon(Y: np.ndarray) -> float:
    """Box (1954) / Greenhouse-Geisser ε directly from the k × k covariance matrix."""
    S = np.cov(Y, rowvar=False)
    k = S.shape[0]
    s_diag, s_all, s_row = np.mean(np.diag(S)), np.mean(S), np.mean(S, axis=1)
    num = k**2 * (s_diag - s_all) ** 2
    den = (k - 1) * (np.sum(S**2) - 2 * k * np.sum(s_row**2) + k**2 * s_all**2)
    return float(num / den)


def test_mauchly_on_a_published_example() -> None:
    m = stats.mauchly(Y_SUPERB)
    assert m.df == 5
    assert m.p == pytest.approx(0.5824, abs=5e-5)
    assert m.W == pytest.approx(0.25001, abs=1e-4)
    assert m.chi2 == pytest.approx(3.7737, abs=1e-3)
    assert m.sphericity


def test_mauchly_by_hand_for_three_conditions_and_basis_invariance() -> None:
    rng = np.random.default_rng(1)
    Y = rng.normal(size=(12, 3)) @ np.array([[1.0, 0.8, 0.1], [0.0, 0.6, 0.2], [0.0, 0.0, 0.3]]) + [10, 11, 12]
    m = stats.mauchly(Y)
    # by hand with another orthonormal contrast basis: a rotation of the Helmert rows
    C = stats.helmert_contrasts(3)
    a = 0.7
    Q = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    Sc = (Q @ C) @ np.cov(Y, rowvar=False) @ (Q @ C).T
    lam = np.linalg.eigvalsh(Sc)
    W = float(np.prod(lam) / np.mean(lam) ** 2)  # p = 2
    chi2 = -(12 - 1 - (2 * 4 + 2 + 2) / 12) * math.log(W)
    assert m.W == pytest.approx(W, rel=1e-10)
    assert m.chi2 == pytest.approx(chi2, rel=1e-10)
    assert m.df == 2 and m.p == pytest.approx(float(sps.chi2.sf(chi2, 2)))
    # strongly unequal variances of the differences: sphericity rejected
    Y2 = np.column_stack((rng.normal(0, 1, 30), rng.normal(0, 1, 30), rng.normal(0, 1, 30)))
    Y2[:, 2] = Y2[:, 1] + rng.normal(0, 0.05, 30)
    assert not stats.mauchly(Y2).sphericity


def test_greenhouse_geisser_epsilon_matches_boxs_formula() -> None:
    rng = np.random.default_rng(2)
    for Y in (Y_SUPERB, Y_HAND, rng.normal(size=(15, 3)) * [1.0, 2.0, 5.0]):
        eps = stats.gg_epsilon(Y)
        assert eps == pytest.approx(_box_epsilon(Y), rel=1e-9)
        assert 1.0 / (Y.shape[1] - 1) - 1e-12 <= eps <= 1.0 + 1e-12
    assert stats.gg_epsilon(Y_SUPERB) == pytest.approx(0.57987, abs=1e-4)


def test_paired_t_and_wilcoxon() -> None:
    b = np.array([10.0, 12.0, 9.0, 11.0, 13.0])
    a = b + np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    res, norm = stats.paired_test(a, b)
    assert norm.normal and res.name == "paired t"
    # mean difference 3, SD √2.5: t = 3 / (√2.5/√5) = 4.2426, df 4
    assert res.statistic == pytest.approx(3 / (math.sqrt(2.5) / math.sqrt(5)))
    assert res.df == (4.0,)
    assert res.p == pytest.approx(2 * float(sps.t.sf(res.statistic, 4)))
    d = np.array([1.0, 1.1, 0.9, 1.0, 1.05, 0.95, 1.0, 20.0, 1.02, 0.98])
    res2, norm2 = stats.paired_test(b.mean() + d, np.full(10, b.mean()))
    assert not norm2.normal and res2.name == "Wilcoxon"
    assert res2.p == pytest.approx(float(sps.wilcoxon(d).pvalue))
    with pytest.raises(ValueError, match="same length"):
        stats.paired_test([1.0, 2.0], [1.0])


def test_bonferroni_and_friedman_path() -> None:
    ph = stats.bonferroni_pairwise(Y_HAND, ["T", "SF", "SH"])
    assert len(ph) == 3
    for p in ph:
        if math.isfinite(p.p):  # T vs SH differ by exactly 4 in every subject: t undefined
            assert p.p_bonferroni == pytest.approx(min(1.0, 3 * p.p))
    # one wildly non-normal condition: Friedman instead of the ANOVA
    recs = []
    rng = np.random.default_rng(5)
    for s in range(10):
        for c, base in (("T", 10.0), ("SF", 8.0), ("SH", 7.0)):
            v = base + rng.normal(0, 0.3) + (30.0 if (c == "SF" and s == 0) else 0.0)
            recs.append({"subject": s, "condition": c, "success": True, "completion_time_s": v})
    a = stats.analyze_metric(recs, "completion_time_s", ["T", "SF", "SH"])
    assert a.omnibus is not None and a.omnibus.name == "Friedman" and a.anova is None
    assert all(p.test == "Wilcoxon" for p in a.posthoc)


def _records(n: int = 8, effect: float = 0.2, conditions: tuple[str, ...] = ("T", "SH")) -> list[dict[str, Any]]:
    rng = np.random.default_rng(11)
    out = []
    for s in range(n):
        skill = rng.normal(0, 1.0)
        for c in conditions:
            for r in range(2):
                f = 1.0 - (effect if c != "T" else 0.0)
                out.append(
                    {
                        "subject": s,
                        "condition": c,
                        "rep": r,
                        "success": True,
                        "completion_time_s": f * (20.0 + 2 * skill) + rng.normal(0, 0.5),
                        "linear_path_m": f * (3.0 + 0.2 * skill) + rng.normal(0, 0.05),
                        "angular_motion_rad": 2.0 + rng.normal(0, 0.2),
                        "retries": 0,
                        "corrections": 2,
                        "clutches": 0,
                        "reason": "completed",
                    }
                )
    out.append({"subject": 0, "condition": "T", "rep": 2, "success": False, "completion_time_s": 90.0})  # ignored
    return out


def test_analysis_table_and_improvement() -> None:
    recs = _records()
    an = stats.analyze(recs)
    assert [a.metric for a in an] == list(stats.METRICS)
    t = an[0]
    assert t.conditions == ("T", "SH") and t.n == 8
    assert t.omnibus is not None and t.omnibus.name in ("paired t", "Wilcoxon")
    assert t.omnibus.p < 0.001
    assert t.improvement_pct["SH"] == pytest.approx(20.0, abs=2.0)
    # per-subject means over the two repetitions, failed trial ignored
    subs, Y = stats.subject_means(recs, "completion_time_s", ["T", "SH"])
    s0 = [r["completion_time_s"] for r in recs if r["subject"] == 0 and r["condition"] == "T" and r["success"]]
    assert Y[0, 0] == pytest.approx(np.mean(s0))
    md = stats.markdown_table(an, title="Experiment #2")
    assert "### Experiment #2" in md and "Completion time (s)" in md and "SH vs T" in md
    assert "+20." in md or "+19." in md or "+21." in md
    assert "| T | 17 |" in stats.success_table(recs, ["T", "SH"])
    m, lo, hi = stats.mean_ci([1.0, 2.0, 3.0])
    assert m == 2.0 and hi - m == pytest.approx(float(sps.t.ppf(0.975, 2)) * 1.0 / math.sqrt(3))


def test_exp1_style_analysis_uses_the_anova() -> None:
    an = stats.analyze(_records(conditions=("T", "SF", "SH")))
    a = an[0]
    assert a.anova is not None and a.omnibus is not None and a.omnibus.name.startswith("RM ANOVA")
    assert len(a.posthoc) == 3
    md = stats.markdown_table(an)
    assert "Mauchly" in md and "ε_GG" in md


def test_plot_writes_a_png(tmp_path: Path) -> None:
    an = stats.analyze(_records(conditions=("T", "SF", "SH")))
    out = plot_metrics(an, tmp_path / "fig" / "exp1.png", title="Experiment #1")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


# ----------------------------------------------------------------------------------------
# runner
# ----------------------------------------------------------------------------------------


def test_plan_is_seeded_randomised_and_blocked() -> None:
    cfg = runner.StudyConfig("exp1", subjects=4, reps=2, seed=9)
    specs = runner.plan_trials(cfg)
    assert len(specs) == 4 * 3 * 2
    assert runner.plan_trials(cfg) == specs
    orders = {tuple((s.condition, s.rep) for s in specs if s.subject == i) for i in range(4)}
    assert len(orders) > 1  # each subject has its own order
    for i in range(4):
        for r in range(2):
            layouts = {s.layout_seed for s in specs if s.subject == i and s.rep == r}
            assert len(layouts) == 1  # the same layout in every condition
    assert specs[0].objects == ("wooden_cube",) and specs[0].task == "cube"
    e2 = runner.plan_trials(runner.StudyConfig("exp2", subjects=2, reps=2))
    assert {s.condition for s in e2} == {"T", "SH"} and e2[0].task == "all" and e2[0].objects is None
    with pytest.raises(runner.StudyError, match="experiments: exp1, exp2"):
        runner.StudyConfig("exp3")
    with pytest.raises(runner.StudyError, match="conditions: T, SF, SH"):
        runner.StudyConfig("exp1", conditions=("X",))


def test_unknown_mode_is_a_clear_error() -> None:
    class Conn:
        def mode(self, name: str) -> None:
            from server.client import ClientError

            raise ClientError("unknown_mode", f"unknown mode {name!r} (allowed: teleop)")

    with pytest.raises(runner.ModeUnavailable, match="no mode 'guided'.*allowed: teleop"):
        runner._set_mode(Conn(), "guided")


def test_results_round_trip(tmp_path: Path) -> None:
    cfg = runner.StudyConfig("exp2", subjects=8)
    recs = [{**r, "experiment": "exp2", "mode": "teleop"} for r in _records() if "rep" in r]
    runner.write_results(tmp_path, cfg, recs)
    back = runner.load_results(tmp_path / "results.csv")
    assert len(back) == len(recs)
    assert back[0]["completion_time_s"] == pytest.approx(recs[0]["completion_time_s"])
    assert back[0]["success"] is True
    assert len(runner.load_results(tmp_path)) == len(recs)


def test_ray_missing_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray → ImportError
    with pytest.raises(runner.StudyError, match=r"pip install -e '\.\[ray\]'"):
        runner._run_ray([], None, "auto", None, lambda r: None)


def test_ray_fan_out_with_a_fake_ray(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: dict[str, Any] = {}
    fake = types.ModuleType("ray")

    class Ref:
        def __init__(self, value: Any) -> None:
            self.value = value

    def init(address: str, ignore_reinit_error: bool) -> None:
        calls["address"] = address

    def remote(num_cpus: int) -> Any:
        def wrap(fn: Any) -> Any:
            return types.SimpleNamespace(remote=lambda *a: Ref(("ran", a[0].key)))

        return wrap

    fake.init = init  # type: ignore[attr-defined]
    fake.remote = remote  # type: ignore[attr-defined]
    fake.wait = lambda refs, num_returns: (refs[:num_returns], refs[num_returns:])  # type: ignore[attr-defined]
    fake.get = lambda ref: ref.value  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "ray", fake)
    specs = runner.plan_trials(runner.StudyConfig("exp2", subjects=2, reps=1))
    got: list[Any] = []
    runner._run_ray(specs, None, "ray://head:10001", None, got.append)
    assert calls["address"] == "ray://head:10001"
    assert sorted(k for _, k in got) == sorted(s.key for s in specs)


# ----------------------------------------------------------------------------------------
# one real trial over the websocket (teleop, lockstep)
# ----------------------------------------------------------------------------------------


def test_one_teleop_trial_end_to_end(tmp_path: Path) -> None:
    from server.harness import serve_in_thread
    from server.sessions import SessionManager

    spec = runner.plan_trials(runner.StudyConfig("exp1", subjects=1, reps=1, conditions=("T",)))[0]
    with serve_in_thread(SessionManager(data_dir=tmp_path)) as url:
        rec = runner.run_trial(spec, url)
    assert rec["success"] is True and rec["reason"] == "completed", rec
    assert rec["in_bin"] == "wooden_cube"
    assert rec["objects_on_table"] == "wooden_cube"
    assert 3.0 < rec["completion_time_s"] < 60.0
    assert 0.8 < rec["linear_path_m"] < 4.0
    assert rec["angular_motion_rad"] > 0.0
    assert rec["grasp_attempts"] >= 1 and rec["looks"] >= 2
    assert rec["errors"] == ""


# ----------------------------------------------------------------------------------------
# the compliant hand (model item 4) against a scripted handle
# ----------------------------------------------------------------------------------------


class _FakeConn:
    """A lockstep 'connection' whose master handle sits at ``hand + offset − lag · ḣ``."""

    clock = "lockstep"

    def __init__(self, offset: np.ndarray, lag_s: float = 0.0) -> None:
        self.offset = np.asarray(offset, dtype=float)
        self.lag_s = lag_s
        self.trials: list[dict[str, Any]] = []
        self.errors: list[dict[str, Any]] = []
        self.t = 0.0
        self.hand = np.array([0.5, 0.0, 0.3])
        self.prev = self.hand.copy()
        self.wxyz = [0.0, 1.0, 0.0, 0.0]  # gripper pointing down

    def hand_pose(self, position: list[float], wxyz: list[float]) -> None:
        self.prev, self.hand = self.hand, np.array(position)
        self.wxyz = list(wxyz)

    def step(self, n: int = 1) -> dict[str, Any]:
        dt = 1e-3 * n
        self.t += dt
        v = (self.hand - self.prev) / dt
        master = self.hand + self.offset - self.lag_s * v
        pose = {"position": self.hand.tolist(), "wxyz": self.wxyz}
        return {
            "t": self.t,
            "hand": pose,
            "slave": pose,
            "master": {"position": master.tolist(), "wxyz": self.wxyz},
            "gripper_width_m": 0.08,
            "clutch": False,
            "objects": {},
            "trial": {"in_bin": []},
        }


def test_compliant_hand_yields_to_a_steady_pull(view: om.SceneView) -> None:
    p = om.OperatorParams(compliance=0.05)
    conn = _FakeConn(np.array([0.01, 0.0, 0.0]))  # the handle is pulled 1 cm along +x
    op = om.VirtualOperator(conn, p, np.random.default_rng(0), view)  # type: ignore[arg-type]
    op.hold(0.2)  # 20 periods
    # y grows by c · (1 cm − dead band) per period while the pull lasts
    assert op.y_p[0] == pytest.approx(20 * 0.05 * (0.01 - p.yield_deadband_m), rel=1e-6)
    assert abs(op.y_p[1]) < 1e-12 and abs(op.y_p[2]) < 1e-12
    # below the dead band nothing is felt
    conn2 = _FakeConn(np.array([0.0, 0.001, 0.0]))
    op2 = om.VirtualOperator(conn2, p, np.random.default_rng(0), view)  # type: ignore[arg-type]
    op2.hold(0.2)
    assert np.allclose(op2.y_p, 0.0)


def test_compliant_hand_does_not_yield_to_its_own_viscous_lag(view: om.SceneView) -> None:
    p = om.OperatorParams(compliance=0.05, lag_model_s=0.12)
    conn = _FakeConn(np.zeros(3), lag_s=0.12)  # the handle trails the moving hand by 0.12 s · ḣ
    op = om.VirtualOperator(conn, p, np.random.default_rng(0), view)  # type: ignore[arg-type]
    op.move(np.array([0.2, 0.0, 0.0]), None, 1.0)
    assert float(np.linalg.norm(op.y_p)) < 0.002  # internal model: (almost) no drift
    naive = om.OperatorParams(compliance=0.05, lag_model_s=0.0)
    conn2 = _FakeConn(np.zeros(3), lag_s=0.12)
    op2 = om.VirtualOperator(conn2, naive, np.random.default_rng(0), view)  # type: ignore[arg-type]
    op2.move(np.array([0.2, 0.0, 0.0]), None, 1.0)
    assert op2.y_p[0] < -0.01  # without it the hand would be dragged back by the damping
    # the hand ends where it was planned plus the yield; the plan absorbs the yield at the next move
    before = op2.base_p + op2.y_p
    op2.move(np.zeros(3), None, 0.1)
    np.testing.assert_allclose(op2.base_p + op2.y_p, before, atol=0.01)
