"""``reset {bin_offset_m}`` (seed 004 §4.3's moved goal): the bin moves on the table, the state, the
regions, the trial record, the in-bin test and the scan cache key follow it; a place off the table
or on an object is refused and changes nothing."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

import scenes
from perception.scan_cache import cache_key
from perception.scan_params import ScanParams
from records.reader import read_record
from server import protocol as P
from server.cell import scene_regions
from server.errors import OutOfRange
from server.session import Session
from server.sim import bin_offset_problem, lay_out
from tests.server.cellrig import LocalCell

SHIFT = (0.0, -0.10)  # 10 cm in y (away from the objects, to the table's edge), as §4.3 moves the bin


@pytest.fixture(scope="module")
def scene() -> scenes.Scene:
    return scenes.load("romans_cell")


def _bin_geoms(scene: scenes.Scene) -> list[int]:
    m = scene.mj_model
    return [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) == scene.bin_body_id]


def test_the_bin_moves_and_what_reads_it_follows(scene: scenes.Scene, tmp_path: Path) -> None:
    c = LocalCell(scene, tmp_path)
    before = c.step("c", 5)
    site0 = c.sim.data.site_xpos[scene.bin_site_id].copy()
    c.handle("c", P.Reset(type="reset", bin_offset_m=SHIFT))
    snap = c.step("c", 5)
    assert snap.state_message()["bin_offset_m"] == list(SHIFT) and before.bin_offset_m == (0.0, 0.0)
    g = _bin_geoms(scene)
    np.testing.assert_allclose(snap.geom_xpos[g] - before.geom_xpos[g], np.tile([*SHIFT, 0.0], (len(g), 1)), atol=1e-9)
    np.testing.assert_allclose(c.sim.data.site_xpos[scene.bin_site_id], site0 + [*SHIFT, 0.0], atol=1e-12)
    # an object put into the moved bin is in the bin; where the bin stood before, it is not
    o = scene.object("wooden_cube")
    for centre, inside in ((site0 + [*SHIFT, 0.0], True), (site0 + [0.0, 0.06, 0.0], False)):
        c.sim.data.qpos[o.qpos_adr : o.qpos_adr + 3] = centre
        mujoco.mj_forward(scene.mj_model, c.sim.data)
        assert ("wooden_cube" in c.cell.monitor.observe(c.sim)[2]) is inside
    # the trial record says where the bin was; a plain reset puts it back
    c.handle("c", P.Reset(type="reset", bin_offset_m=SHIFT))
    c.step("c", 5)
    c.handle("c", P.TrialStart(type="trial_start", task="cube"))
    c.step("c", 20)
    c.handle("c", P.TrialStop(type="trial_stop"))
    c.step("c", 1)
    assert c.cell.trial_summaries[-1]["record"]

    assert read_record(Path(c.cell.trial_summaries[-1]["record"])).meta["bin_offset_m"] == list(SHIFT)
    c.handle("c", P.Reset(type="reset"))
    assert c.step("c", 5).bin_offset_m == (0.0, 0.0)
    np.testing.assert_allclose(c.sim.data.site_xpos[scene.bin_site_id], site0, atol=1e-12)


def test_the_scan_cache_key_and_the_regions_carry_the_bin(scene: scenes.Scene) -> None:
    data = scene.make_data()
    key0 = cache_key(scene, data, ScanParams())
    at = int(scene.mj_model.body_mocapid[scene.bin_body_id])
    data.mocap_pos[at, 1] -= 0.10
    assert cache_key(scene, data, ScanParams()) != key0
    r0, r1 = scene_regions(scene), scene_regions(scene, SHIFT)
    np.testing.assert_allclose(np.subtract(r1["bin"]["center_m"], r0["bin"]["center_m"]), [*SHIFT, 0.0], atol=1e-12)
    assert r1["bin"]["half_m"] == r0["bin"]["half_m"] and r1["workspace"] == r0["workspace"]


def test_a_bin_off_the_table_or_on_an_object_is_refused(scene: scenes.Scene) -> None:
    data = scene.make_data()
    lay_out(scene, data, 0)
    present = tuple(o.name for o in scene.objects)
    assert bin_offset_problem(scene, data, SHIFT, present) is None
    assert "off the table top" in str(bin_offset_problem(scene, data, (-0.10, 0.0), present))
    on = bin_offset_problem(scene, data, (0.15, 0.15), present)  # onto the object at (0.68, -0.30)
    assert on is not None and "within 2 cm of" in on
    name = on.split("of ")[1].split(" at")[0]
    assert bin_offset_problem(scene, data, (0.15, 0.15), tuple(n for n in present if n != name)) is None


def test_the_session_refuses_a_bad_bin_offset_and_changes_nothing(scene: scenes.Scene, tmp_path: Path) -> None:
    sess = Session(scene, clock="lockstep")
    try:
        cid = sess.connect()
        sess.handle(cid, P.TakeControl(type="take_control"))
        t0 = sess.step(cid, 50).t
        for bad in ((-0.10, 0.0), (0.15, 0.15)):
            with pytest.raises(OutOfRange):
                sess.handle(cid, P.Reset(type="reset", bin_offset_m=bad))
        with pytest.raises(ValueError):
            P.Reset(type="reset", bin_offset_m=(0.0, 0.2))  # beyond ±0.15 m: refused by the message
        snap = sess.step(cid, 5)
        assert snap.t > t0 and snap.bin_offset_m == (0.0, 0.0) and sess.regions == scene_regions(scene)
        sess.handle(cid, P.Reset(type="reset", bin_offset_m=SHIFT))
        assert sess.step(cid, 5).bin_offset_m == SHIFT and sess.regions == scene_regions(scene, SHIFT)
        assert sess.summary()["regions"] == scene_regions(scene, SHIFT)
    finally:
        sess.close()
