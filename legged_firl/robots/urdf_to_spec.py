"""Turn an example-robot-data URDF into a MuJoCo ``MjSpec`` a batched simulator can use.

Raw URDFs from example-robot-data fail in MuJoCo: dummy links carry degenerate inertias and
meshes use ``package://`` paths. We drop visuals (only collision primitives are simulated),
clamp degenerate inertias to their diagonal, fuse fixed links, add a free joint, replace
cylinders by capsules, keep collision only for feet / base / thighs / shanks against terrain,
and add PD position actuators with the recipe's gains.
"""

from __future__ import annotations

import importlib.metadata
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

from legged_firl.errors import ConfigError
from legged_firl.robots.recipe import RobotRecipe

ROBOT_DATA_ENV = "LEGGED_FIRL_ROBOT_DATA"
"""Environment variable naming a folder that holds example-robot-data's ``robots/`` tree."""

FOOT_GEOM_FMT = "{leg}_foot"
THIGH_GEOM_FMT = "{leg}_thigh_collision"
SHANK_GEOM_FMT = "{leg}_shank_collision"
BASE_GEOM = "base_collision"

ROBOT_CONTYPE = 1
"""Robot geoms collide with terrain (conaffinity 1) but not with each other (conaffinity 0)."""


def robot_data_dir(override: str | os.PathLike | None = None) -> Path:
    """Folder holding example-robot-data's robot descriptions.

    Order: ``override``, then ``$LEGGED_FIRL_ROBOT_DATA``, then the installed distribution.
    """
    candidate = override or os.environ.get(ROBOT_DATA_ENV)
    if candidate:
        path = Path(candidate)
        if (path / "robots").is_dir():
            path = path / "robots"
        if not path.is_dir():
            raise ConfigError(f"robot data directory {str(path)!r} does not exist")
        return path
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise ConfigError(
            f"example-robot-data is not installed; install it or set ${ROBOT_DATA_ENV} to its robots/ folder"
        ) from None
    return Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))


def _clean_urdf(text: str) -> str:
    """Drop visuals and massless inertials; clamp non-positive-definite inertias to their diagonal."""
    root = ET.fromstring(text)
    for link in root.iter("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
        inertial = link.find("inertial")
        if inertial is None:
            continue
        mass = float(inertial.find("mass").get("value"))  # type: ignore[union-attr]
        if mass <= 0.0:
            link.remove(inertial)
            continue
        inertia = inertial.find("inertia")
        if inertia is None:
            continue
        keys = (("ixx", "ixy", "ixz"), ("ixy", "iyy", "iyz"), ("ixz", "iyz", "izz"))
        matrix = np.array([[float(inertia.get(k, 0.0)) for k in row] for row in keys])
        if np.linalg.eigvalsh(matrix).min() <= 0.0:
            # Keep the body's mass and rough inertia rather than deleting it: MuJoCo refuses a
            # degenerate inertia, and a deleted body would lose its mass.
            for key in ("ixy", "ixz", "iyz"):
                inertia.set(key, "0")
            for key in ("ixx", "iyy", "izz"):
                inertia.set(key, repr(max(float(inertia.get(key, 0.0)), 1e-6)))
    compiler = ET.SubElement(ET.SubElement(root, "mujoco"), "compiler")
    compiler.set("discardvisual", "true")
    compiler.set("fusestatic", "true")
    compiler.set("balanceinertia", "true")
    # Bodies without an <inertial> are massless in the URDF; MuJoCo would otherwise give them
    # the mass of their collision geoms at water density.
    compiler.set("inertiafromgeom", "false")
    return ET.tostring(root, encoding="unicode")


def _largest(geoms: list[mujoco.MjsGeom], geom_type: int) -> mujoco.MjsGeom | None:
    candidates = [g for g in geoms if g.type == geom_type]
    return max(candidates, key=lambda g: float(np.prod(g.size[:3] + 1e-9))) if candidates else None


def build_robot_spec(recipe: RobotRecipe, data_dir: str | os.PathLike | None = None) -> mujoco.MjSpec:
    """Build the robot's ``MjSpec`` (not compiled): free base, capsules, named collision geoms, actuators."""
    urdf_path = robot_data_dir(data_dir) / recipe.description_dir / recipe.urdf
    if not urdf_path.is_file():
        raise ConfigError(f"URDF {str(urdf_path)!r} of robot {recipe.name!r} not found")
    spec = mujoco.MjSpec.from_string(_clean_urdf(urdf_path.read_text()))
    spec.modelname = recipe.name

    base = spec.body(recipe.base_body)
    if base is None:
        raise ConfigError(f"robot {recipe.name!r}: base body {recipe.base_body!r} not in the URDF")
    base.add_freejoint(name="root")
    base.pos = [0.0, 0.0, recipe.base_height_m]

    keep: set[str] = set()
    for body in spec.bodies:
        for geom in body.geoms:
            if geom.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
                geom.type = mujoco.mjtGeom.mjGEOM_CAPSULE
            geom.contype = 0
            geom.conaffinity = 0

    def name_geom(geom: mujoco.MjsGeom | None, name: str, what: str) -> None:
        if geom is None:
            raise ConfigError(f"robot {recipe.name!r}: no {what} geom found for {name!r}")
        geom.name = name
        geom.contype = ROBOT_CONTYPE
        keep.add(name)

    # Fixed links are fused at compile time; before that, their geoms still sit in their own
    # bodies, so collect each leg's geoms from the named body and its fixed descendants.
    def subtree_geoms(body: mujoco.MjsBody) -> list[mujoco.MjsGeom]:
        out = list(body.geoms)
        for child in body.bodies:
            if not child.joints:
                out += subtree_geoms(child)
        return out

    name_geom(_largest(subtree_geoms(base), mujoco.mjtGeom.mjGEOM_BOX), BASE_GEOM, "base box")
    for leg in recipe.legs:
        thigh = spec.body(f"{leg}_{recipe.thigh_body_suffix}")
        foot_body = spec.body(f"{leg}_{recipe.foot_body_suffix}")
        if thigh is None or foot_body is None:
            raise ConfigError(f"robot {recipe.name!r}: leg {leg!r} bodies not found")
        name_geom(_largest(subtree_geoms(thigh), mujoco.mjtGeom.mjGEOM_BOX), THIGH_GEOM_FMT.format(leg=leg), "thigh")
        shank_geoms = subtree_geoms(foot_body)
        name_geom(_largest(shank_geoms, mujoco.mjtGeom.mjGEOM_BOX), SHANK_GEOM_FMT.format(leg=leg), "shank")
        name_geom(_largest(shank_geoms, mujoco.mjtGeom.mjGEOM_SPHERE), FOOT_GEOM_FMT.format(leg=leg), "foot sphere")

    act = recipe.actuator
    for joint_name in recipe.joint_names:
        joint = spec.joint(joint_name)
        if joint is None:
            raise ConfigError(f"robot {recipe.name!r}: joint {joint_name!r} not in the URDF")
        joint.armature = 0.01
        actuator = spec.add_actuator(name=joint_name, target=joint_name)
        actuator.trntype = mujoco.mjtTrn.mjTRN_JOINT
        actuator.set_to_position(kp=act.kp, kv=act.kd)
        actuator.forcelimited = True
        actuator.forcerange = [-act.effort_limit, act.effort_limit]
        actuator.ctrllimited = False

    qpos0 = [0.0, 0.0, recipe.base_height_m, 1.0, 0.0, 0.0, 0.0] + [recipe.default_angle(j) for j in recipe.joint_names]
    ctrl0 = [recipe.default_angle(j) for j in recipe.joint_names]
    spec.add_key(name="stand", qpos=qpos0, ctrl=ctrl0)
    return spec
