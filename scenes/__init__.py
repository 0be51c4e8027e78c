"""Scenes: MJCF cells and their loader, one source of truth for MuJoCo and Pinocchio.

``scenes.load(name)`` returns a :class:`Scene` with the compiled MuJoCo model of the whole cell,
a Pinocchio model of each arm loaded from that arm's own MJCF file, and the names, indices and
regions that later code needs (objects, bin, cameras, joint and actuator addresses).

Pitfalls handled here (``shared/notes/libraries.md``): Pinocchio's MJCF loader reads only the
first top-level body, so each arm lives in its own file; it also drops the placement of that
root body (seen with pin 4.1), so the base placement is taken from the compiled MuJoCo model and
put back into the Pinocchio model; the gripper's finger slides are locked with
``buildReducedModel`` so that the arm model has exactly ``nq == 6``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

__all__ = [
    "ArmModel",
    "Scene",
    "SceneError",
    "SceneModelError",
    "SceneObject",
    "UnknownObjectError",
    "UnknownSceneError",
    "load",
    "names",
    "relayout",
]

HERE = Path(__file__).resolve().parent
FloatArray = NDArray[np.float64]


class SceneError(Exception):
    """Base class of every error raised by ``scenes``."""


class UnknownSceneError(SceneError, KeyError):
    """An unknown scene name; the message lists the available scenes."""

    code = "unknown_scene"

    def __str__(self) -> str:
        return str(self.args[0])


class UnknownObjectError(SceneError, KeyError):
    """An unknown object name; the message lists the scene's objects."""

    def __str__(self) -> str:
        return str(self.args[0])


class SceneModelError(SceneError, RuntimeError):
    """A scene whose files cannot be used (arm model, joint limits, object layout)."""


@dataclass(frozen=True)
class SceneSpec:
    """Per-cell constants (dm_control style): files, names and regions."""

    name: str
    cell_xml: str
    arm_files: tuple[str, ...]
    arm_prefixes: tuple[str, ...]
    objects: tuple[str, ...]
    bin_body: str
    bin_site: str
    table_geom: str
    # Region (x_min, x_max, y_min, y_max) of the table where seeds may lay objects (m, world).
    layout_region: tuple[float, float, float, float]
    home_key: str = "home"
    description: str = ""


SPECS: dict[str, SceneSpec] = {
    "romans_cell": SceneSpec(
        name="romans_cell",
        cell_xml="romans_cell/cell.xml",
        arm_files=("romans_cell/arm1_gripper.xml", "romans_cell/arm2_camera.xml"),
        arm_prefixes=("a1_", "a2_"),
        objects=("cardboard_container", "wooden_cube", "l_shape_small", "l_shape_large"),
        bin_body="bin",
        bin_site="bin_region",
        table_geom="table",
        layout_region=(0.40, 0.74, -0.30, 0.30),
        description="Sort-and-segregation cell of seed 001 §4.1: two Viper s850, four objects, a bin.",
    ),
}


def names() -> list[str]:
    """The names of the available scenes."""
    return sorted(SPECS)


@dataclass(frozen=True)
class ArmModel:
    """One arm: its Pinocchio model (nq = 6, world frame) and its MuJoCo addresses.

    ``model`` is immutable by convention (Pinocchio style); make a ``data`` per thread with
    ``model.createData()``. ``tcp_frame_id`` is the tool centre point frame S (gripper) or the
    camera frame (arm 2).
    """

    prefix: str
    xml_path: Path
    model: pin.Model
    tcp_frame_id: int
    q_min: FloatArray  # (6,) rad, ViSP software limits
    q_max: FloatArray  # (6,) rad
    qpos_adr: NDArray[np.int_]  # (6,) addresses in MuJoCo qpos
    dof_adr: NDArray[np.int_]  # (6,) addresses in MuJoCo qvel
    actuator_ids: NDArray[np.int_]  # (6,) MuJoCo actuators (position servos)
    q_home: FloatArray  # (6,) rad
    tcp_site_id: int  # MuJoCo site of the same frame


@dataclass(frozen=True)
class SceneObject:
    name: str
    body_id: int
    geom_ids: tuple[int, ...]
    qpos_adr: int  # address of the free joint's 7 qpos
    dof_adr: int
    mass_kg: float
    footprint_radius_m: float  # radius of the object's bounding circle about the body origin


@dataclass(frozen=True)
class Scene:
    """Everything later code needs about a cell."""

    name: str
    spec: SceneSpec
    xml_path: Path
    mj_model: mujoco.MjModel
    arms: tuple[ArmModel, ...]  # arms[0]: gripper arm, arms[1]: camera arm
    objects: tuple[SceneObject, ...]
    finger_qpos_adr: NDArray[np.int_]  # (2,)
    finger_actuator_ids: NDArray[np.int_]  # (2,)
    finger_geom_ids: tuple[int, ...]
    gripper_max_width_m: float
    bin_body_id: int
    bin_site_id: int
    table_geom_id: int
    home_key_id: int
    cameras: dict[str, int] = field(default_factory=dict)

    @property
    def gripper_arm(self) -> ArmModel:
        return self.arms[0]

    @property
    def camera_arm(self) -> ArmModel:
        return self.arms[1]

    def object(self, name: str) -> SceneObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise UnknownObjectError(f"unknown object {name!r}; objects: {[o.name for o in self.objects]}")

    def make_data(self) -> mujoco.MjData:
        """A fresh MjData at the home keyframe."""
        data = mujoco.MjData(self.mj_model)
        mujoco.mj_resetDataKeyframe(self.mj_model, data, self.home_key_id)
        mujoco.mj_forward(self.mj_model, data)
        return data


def _arm_model(mj: mujoco.MjModel, spec_path: Path, prefix: str, home_qpos: FloatArray) -> ArmModel:
    full = pin.buildModelFromMJCF(str(spec_path))
    lock = [j for j in range(1, full.njoints) if full.names[j].startswith(prefix + "finger")]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    if model.nq != 6:
        raise SceneModelError(f"{spec_path.name}: expected a 6-DoF arm, Pinocchio read nq={model.nq}")
    # Put back the root body's placement that the MJCF loader drops.
    base = mj.body(prefix + "base")
    quat = np.array(mj.body_quat[base.id], dtype=float)  # wxyz
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, quat)
    oMb = pin.SE3(R.reshape(3, 3), np.array(mj.body_pos[base.id], dtype=float))
    model.jointPlacements[1] = oMb * model.jointPlacements[1]
    for i in range(model.nframes):
        fr = model.frames[i]  # returned by value: modify, then write back
        if fr.parentJoint == 0 and fr.name != "universe":
            fr.placement = oMb * fr.placement
            model.frames[i] = fr
    joints = [mj.joint(f"{prefix}j{i}") for i in range(1, 7)]
    qpos_adr = np.array([mj.jnt_qposadr[j.id] for j in joints])
    dof_adr = np.array([mj.jnt_dofadr[j.id] for j in joints])
    act = np.array([mj.actuator(f"{prefix}j{i}").id for i in range(1, 7)])
    q_min = np.array([mj.jnt_range[j.id][0] for j in joints])
    q_max = np.array([mj.jnt_range[j.id][1] for j in joints])
    for name, arr in (("lower", model.lowerPositionLimit), ("upper", model.upperPositionLimit)):
        ref = q_min if name == "lower" else q_max
        if not np.allclose(arr, ref):
            raise SceneModelError(f"{spec_path.name}: Pinocchio and MuJoCo disagree on {name} joint limits")
    q_min.setflags(write=False)
    q_max.setflags(write=False)
    q_home = np.array(home_qpos[qpos_adr], dtype=float)
    q_home.setflags(write=False)
    return ArmModel(
        prefix=prefix,
        xml_path=spec_path,
        model=model,
        tcp_frame_id=model.getFrameId(prefix + "tcp"),
        q_min=q_min,
        q_max=q_max,
        qpos_adr=qpos_adr,
        dof_adr=dof_adr,
        actuator_ids=act,
        q_home=q_home,
        tcp_site_id=mj.site(prefix + "tcp").id,
    )


def load(name: str = "romans_cell") -> Scene:
    """Load scene ``name``; raises :class:`UnknownSceneError` listing the available scenes."""
    if not isinstance(name, str) or name not in SPECS:
        raise UnknownSceneError(f"unknown scene {name!r}; available scenes: {', '.join(names())}")
    spec = SPECS[name]
    xml_path = HERE / spec.cell_xml
    mj = mujoco.MjModel.from_xml_path(str(xml_path))
    home = mj.key(spec.home_key)
    arms = tuple(
        _arm_model(mj, HERE / f, p, np.array(home.qpos)) for f, p in zip(spec.arm_files, spec.arm_prefixes, strict=True)
    )
    objects = []
    for oname in spec.objects:
        b = mj.body(oname)
        geoms = tuple(g for g in range(mj.ngeom) if mj.geom_bodyid[g] == b.id)
        radius = 0.0
        for g in geoms:
            c = np.array(mj.geom_pos[g][:2])
            half = np.array(mj.geom_size[g][:2])
            radius = max(radius, float(np.linalg.norm(np.abs(c) + half)))
        j = mj.body_jntadr[b.id]
        objects.append(
            SceneObject(
                name=oname,
                body_id=b.id,
                geom_ids=geoms,
                qpos_adr=int(mj.jnt_qposadr[j]),
                dof_adr=int(mj.jnt_dofadr[j]),
                mass_kg=float(mj.body_mass[b.id]),
                footprint_radius_m=radius,
            )
        )
    p = spec.arm_prefixes[0]
    fingers = [mj.joint(p + "finger_left"), mj.joint(p + "finger_right")]
    finger_bodies = {mj.jnt_bodyid[f.id] for f in fingers}
    cams = {mj.camera(i).name: i for i in range(mj.ncam)}
    return Scene(
        name=name,
        spec=spec,
        xml_path=xml_path,
        mj_model=mj,
        arms=arms,
        objects=tuple(objects),
        finger_qpos_adr=np.array([mj.jnt_qposadr[f.id] for f in fingers]),
        finger_actuator_ids=np.array([mj.actuator(p + "finger_left").id, mj.actuator(p + "finger_right").id]),
        finger_geom_ids=tuple(g for g in range(mj.ngeom) if mj.geom_bodyid[g] in finger_bodies),
        gripper_max_width_m=float(sum(mj.jnt_range[f.id][1] for f in fingers)),
        bin_body_id=mj.body(spec.bin_body).id,
        bin_site_id=mj.site(spec.bin_site).id,
        table_geom_id=mj.geom(spec.table_geom).id,
        home_key_id=home.id,
        cameras=cams,
    )


def _draw_layout(scene: Scene, rng: np.random.Generator) -> list[tuple[FloatArray, float]] | None:
    """One try at laying every object (origin (2,), yaw); None if an object found no free place."""
    x0, x1, y0, y1 = scene.spec.layout_region
    placed: list[tuple[np.ndarray, float]] = []
    poses: list[tuple[FloatArray, float]] = []
    for obj in scene.objects:
        for _ in range(1000):
            yaw = rng.uniform(-np.pi, np.pi)
            c, s = np.cos(yaw), np.sin(yaw)
            # centre of the footprint in the body frame
            geoms = obj.geom_ids
            centre_b = np.mean([scene.mj_model.geom_pos[g][:2] for g in geoms], axis=0)
            centre_w = rng.uniform([x0, y0], [x1, y1])
            origin = centre_w - np.array([c * centre_b[0] - s * centre_b[1], s * centre_b[0] + c * centre_b[1]])
            r = obj.footprint_radius_m - float(np.linalg.norm(centre_b)) * 0.5
            if all(np.linalg.norm(centre_w - pc) > r + rc + 0.02 for pc, rc in placed):
                placed.append((centre_w, r))
                poses.append((origin, float(yaw)))
                break
        else:
            return None
    return poses


def relayout(scene: Scene, data: mujoco.MjData, seed: int) -> None:
    """Lay the objects at random non-overlapping poses on the table (deterministic in ``seed``).

    Positions are drawn uniformly in the spec's ``layout_region`` (chosen inside the gripper
    arm's top-down reach), yaw uniformly; a draw is kept only if its bounding circle keeps 2 cm
    from every object already laid. Writes qpos of the free joints and zeroes their velocities;
    call ``mj_forward`` afterwards.
    """
    poses = None
    for attempt in range(50):  # attempt 0 is the historical layout of ``seed``; a dead end re-draws
        rng = np.random.default_rng(seed if attempt == 0 else [seed, attempt])
        poses = _draw_layout(scene, rng)
        if poses is not None:
            break
    if poses is None:  # pragma: no cover - the region is large enough for the four objects
        raise SceneModelError("could not lay the objects without overlap")
    for obj, (origin, yaw) in zip(scene.objects, poses, strict=True):
        adr = obj.qpos_adr
        data.qpos[adr : adr + 3] = [origin[0], origin[1], 0.0005]
        data.qpos[adr + 3 : adr + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        data.qvel[obj.dof_adr : obj.dof_adr + 6] = 0.0
