"""The ANYmal-C recipe compiles into a MuJoCo model with the right mass, actuators and named geoms."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from legged_firl.errors import ConfigError
from legged_firl.robots import FOOT_GEOM_FMT, THIGH_GEOM_FMT, build_robot_spec, load_robot_recipe, robot_data_dir


@pytest.fixture(scope="module")
def anymal():
    recipe = load_robot_recipe("anymal_c")
    return recipe, build_robot_spec(recipe).compile()


def test_anymal_has_12_actuators_and_52kg(anymal):
    recipe, model = anymal
    assert model.nu == 12
    assert [model.actuator(i).name for i in range(model.nu)] == recipe.joint_names
    assert abs(float(model.body_mass.sum()) - 52.1) / 52.1 < 0.01
    assert model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE


def test_collision_geoms_are_named_primitives(anymal):
    recipe, model = anymal
    colliding = [model.geom(g).name for g in range(model.ngeom) if model.geom_contype[g]]
    for leg in recipe.legs:
        assert FOOT_GEOM_FMT.format(leg=leg) in colliding
        assert THIGH_GEOM_FMT.format(leg=leg) in colliding
        assert model.geom_type[model.geom(FOOT_GEOM_FMT.format(leg=leg)).id] == mujoco.mjtGeom.mjGEOM_SPHERE
    assert "base_collision" in colliding
    assert not any(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER for g in range(model.ngeom))
    assert not any(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH for g in range(model.ngeom))


def test_standing_keyframe_matches_recipe(anymal):
    recipe, model = anymal
    key = model.key("stand")
    np.testing.assert_allclose(key.ctrl, [recipe.default_angle(j) for j in recipe.joint_names])
    assert key.qpos[2] == pytest.approx(recipe.base_height_m)


def test_robot_data_override(monkeypatch, tmp_path):
    real = robot_data_dir()
    monkeypatch.setenv("LEGGED_FIRL_ROBOT_DATA", str(real))
    assert robot_data_dir() == real
    monkeypatch.setenv("LEGGED_FIRL_ROBOT_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(ConfigError, match="nowhere"):
        robot_data_dir()


def test_unknown_robot_names_known_ones():
    with pytest.raises(ConfigError, match="anymal_c"):
        load_robot_recipe("spot_mini")
