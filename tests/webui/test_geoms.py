"""webui.geoms: every visible geom of the cell becomes a mesh of the right size."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import scenes
from webui.geoms import PLANE_DEFAULT_HALF_M, drawings

XML = """
<mujoco>
  <asset>
    <mesh name="tet" vertex="0 0 0  0.1 0 0  0 0.1 0  0 0 0.1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.1"/>
    <geom name="hidden_alpha" type="sphere" size="0.1" rgba="1 0 0 0"/>
    <geom name="hidden_group" type="box" size="0.1 0.1 0.1" group="3"/>
    <body name="b" pos="0 0 1">
      <freejoint/>
      <geom name="box" type="box" size="0.1 0.2 0.3" rgba="1 0 0 0.5"/>
      <geom name="sphere" type="sphere" size="0.05"/>
      <geom name="capsule" type="capsule" size="0.02 0.1"/>
      <geom name="cylinder" type="cylinder" size="0.03 0.04"/>
      <geom name="ellipsoid" type="ellipsoid" size="0.01 0.02 0.03"/>
      <geom name="tet" type="mesh" mesh="tet"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(XML)


def test_visible_geoms_only(model: mujoco.MjModel) -> None:
    names = [model.geom(d.geom_id).name for d in drawings(model)]
    assert names == ["floor", "box", "sphere", "capsule", "cylinder", "ellipsoid", "tet"]


def test_extents_match_mujoco_sizes(model: mujoco.MjModel) -> None:
    by = {model.geom(d.geom_id).name: d for d in drawings(model)}
    half = {k: np.abs(d.vertices).max(axis=0) for k, d in by.items()}
    np.testing.assert_allclose(half["box"], [0.1, 0.2, 0.3], atol=1e-6)
    np.testing.assert_allclose(half["sphere"], [0.05] * 3, atol=1e-6)
    np.testing.assert_allclose(half["capsule"], [0.02, 0.02, 0.12], atol=1e-6)  # along z
    np.testing.assert_allclose(half["cylinder"], [0.03, 0.03, 0.04], atol=1e-6)
    np.testing.assert_allclose(half["ellipsoid"], [0.01, 0.02, 0.03], atol=1e-6)
    np.testing.assert_allclose(half["floor"], [PLANE_DEFAULT_HALF_M, PLANE_DEFAULT_HALF_M, 0.0])
    assert by["tet"].faces.shape == (4, 3) and by["tet"].faces.max() < len(by["tet"].vertices)


def test_colour_opacity_and_static(model: mujoco.MjModel) -> None:
    by = {model.geom(d.geom_id).name: d for d in drawings(model)}
    assert by["box"].color == (255, 0, 0) and by["box"].opacity == pytest.approx(0.5)
    assert by["sphere"].opacity is None
    assert by["floor"].static and not by["box"].static
    assert len({d.node_name for d in by.values()}) == len(by)


def test_every_scene_draws() -> None:
    for name in scenes.names():
        m = scenes.load(name).mj_model
        ds = drawings(m)
        assert ds, name
        for d in ds:
            assert np.isfinite(d.vertices).all() and d.vertices.dtype == np.float32
            assert d.faces.dtype == np.uint32 and d.faces.max() < len(d.vertices)
