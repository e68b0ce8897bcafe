"""`recede.Robot`: the registry's arms and any URDF, against the URDF itself (parsed here)
and against `recede robots`."""

import filecmp
import math
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from conftest import PANDA_HOME, REPO, example_robot_data_urdf, reduced_model

import recede

PANDA_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


def urdf_limits(path):
    """name -> (lower, upper, velocity, effort) of every joint with a <limit>."""
    out = {}
    for joint in ET.parse(path).getroot().iter("joint"):
        limit = joint.find("limit")
        if limit is None:
            continue
        out[joint.get("name")] = tuple(
            float(limit.get(key, default))
            for key, default in [
                ("lower", "0"),
                ("upper", "0"),
                ("velocity", "inf"),
                ("effort", "inf"),
            ]
        )
    return out


def test_panda_joints(panda):
    assert panda.name == "panda"
    assert list(panda.joint_names) == PANDA_JOINTS
    assert (panda.nq, panda.nv) == (7, 7)
    assert panda.dynamics == "pinocchio"
    assert np.array_equal(panda.home, PANDA_HOME)
    assert np.array_equal(panda.neutral(), np.zeros(7))
    assert np.array_equal(panda.configuration(PANDA_HOME), PANDA_HOME)


def test_panda_urdf_is_example_robot_datas(panda, panda_urdf):
    assert filecmp.cmp(panda.urdf, panda_urdf, shallow=False)


def test_panda_limits_are_the_urdfs(panda, panda_urdf):
    limits = urdf_limits(panda_urdf)
    for i, name in enumerate(PANDA_JOINTS):
        lower, upper, velocity, effort = limits[name]
        assert panda.lower[i] == lower, name
        assert panda.upper[i] == upper, name
        assert panda.velocity_limit[i] == velocity, name
        assert panda.effort_limit[i] == effort, name
    for key in ["lower", "upper", "velocity_limit", "effort_limit", "home"]:
        assert np.shape(getattr(panda, key)) == (7,), key


def test_planar_arm_is_closed_form(planar):
    assert list(planar.joint_names) == ["joint1", "joint2"]
    # The closed-form model's name: the registry's `native` or its Rust type's.
    assert planar.dynamics == "planar_2link"
    assert recede.Robot("joint_1dof").dynamics == "joint_1dof"
    # The same URDF by path is a bare URDF: Pinocchio.
    assert recede.Robot.from_urdf(planar.urdf).dynamics == "pinocchio"
    assert np.array_equal(planar.home, [0.3, 0.5])
    assert np.array_equal(planar.lower, [-math.pi, -math.pi])
    assert np.array_equal(planar.upper, [math.pi, math.pi])
    assert np.array_equal(planar.velocity_limit, [10.0, 10.0])
    assert np.array_equal(planar.effort_limit, [200.0, 200.0])
    assert filecmp.cmp(planar.urdf, REPO / "robots" / "planar_2link.urdf", shallow=False)


def test_from_urdf_with_locked_fingers(panda_urdf, panda):
    arm = recede.Robot.from_urdf(panda_urdf, lock=["panda_finger_joint1", "panda_finger_joint2"])
    assert list(arm.joint_names) == PANDA_JOINTS
    assert (arm.nq, arm.nv) == (7, 7)
    assert arm.name == "panda"  # the URDF's robot name
    # A bare URDF: recede track's home, 0 where that leaves a tenth of the range on both
    # sides, else mid-range (panda_joint4's range is all negative, panda_joint6's starts at
    # -0.0175), and recede track's reference defaults.
    want = [
        0.0 if lo + 0.1 * (hi - lo) <= 0.0 <= hi - 0.1 * (hi - lo) else 0.5 * (lo + hi)
        for lo, hi in zip(panda.lower, panda.upper)
    ]
    assert want[3] != 0.0 and want[5] != 0.0
    assert np.array_equal(arm.home, want)
    assert (arm.default_amplitude, arm.default_frequency) == (0.3, 0.5)
    for key in ["lower", "upper", "velocity_limit", "effort_limit"]:
        assert np.array_equal(getattr(arm, key), getattr(panda, key)), key
    # The same dynamics as the registry's Panda.
    q = np.asarray(PANDA_HOME)
    assert np.array_equal(recede.linearize(arm, q=q)["M"], recede.linearize(panda)["M"])


def test_from_urdf_lock_at_a_position_and_home(panda_urdf, panda_pin):
    lock = {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0, "panda_joint7": 0.4}
    home = [0.1, -0.5, 0.0, -2.0, 0.0, 1.5]
    arm = recede.Robot.from_urdf(str(panda_urdf), lock=lock, home=home)
    assert list(arm.joint_names) == PANDA_JOINTS[:6]
    assert (arm.nq, arm.nv) == (6, 6)
    assert np.array_equal(arm.home, home)
    # The mass matrix is that of Pinocchio's model with joint 7 fixed at 0.4 rad: the hand
    # turned about the flange, which moves the reduced last body's inertia.
    model = reduced_model(panda_urdf, lock)
    m = pin.crba(model, model.createData(), np.asarray(home))
    m = np.triu(m) + np.triu(m, 1).T
    assert np.array_equal(recede.linearize(arm)["M"], m)
    # The sine reference moves around the given home.
    s = recede.Reference.sine(arm, duration=0.1).sample(arm)
    assert np.array_equal(s["theta"][0], home)


def test_from_urdf_lock_as_names_locks_at_zero(panda_urdf):
    by_name = recede.Robot.from_urdf(
        panda_urdf, lock=["panda_finger_joint1", "panda_finger_joint2", "panda_joint7"]
    )
    by_map = recede.Robot.from_urdf(
        panda_urdf,
        lock={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0, "panda_joint7": 0.0},
    )
    q = np.zeros(6)
    assert np.array_equal(recede.linearize(by_name, q=q)["M"], recede.linearize(by_map, q=q)["M"])


def test_from_urdf_without_lock(panda_urdf):
    # Every moving joint stays; the Panda's second finger mimics the first, which recede
    # does not model: the error says to lock it.
    ur5_urdf = example_robot_data_urdf("ur_description/urdf/ur5_robot.urdf")
    arm = recede.Robot.from_urdf(ur5_urdf)
    assert list(arm.joint_names) == list(recede.Robot("ur5").joint_names)
    assert arm.nv == 6
    with pytest.raises(recede.Error, match="panda_finger_joint2.*mimic|mimic.*panda_finger_joint2"):
        recede.Robot.from_urdf(panda_urdf)


def test_other_registry_robot_from_its_urdf():
    # UR5: no locks; the URDF's limits (the registry overrides none).
    ur5 = recede.Robot("ur5")
    path = example_robot_data_urdf("ur_description/urdf/ur5_robot.urdf")
    limits = urdf_limits(path)
    assert ur5.nv == 6
    for i, name in enumerate(ur5.joint_names):
        assert (ur5.lower[i], ur5.upper[i], ur5.velocity_limit[i], ur5.effort_limit[i]) == limits[
            name
        ]


def test_robots_lists_the_registry(cli):
    lines = cli("robots").splitlines()
    assert lines[0].split()[0] == "robot"
    names = [line.split()[0] for line in lines[1:] if line.strip()]
    assert recede.robots() == names
    assert "panda" in names and "planar_2link" in names


def test_continuous_joints_have_two_coordinates():
    # Kinova: 3 continuous joints, each (cos θ, sin θ) in q; unlimited where the URDF has
    # no <limit> range. configuration() is Pinocchio's q = neutral ⊕ θ (to rounding: recede
    # integrates natively).
    kinova = recede.Robot("kinova")
    assert (kinova.nq, kinova.nv) == (9, 6)
    model = pin.buildModelFromUrdf(
        str(example_robot_data_urdf("kinova_description/robots/kinova.urdf"))
    )
    assert list(model.names)[1:] == list(kinova.joint_names)
    assert np.array_equal(kinova.neutral(), pin.neutral(model))
    continuous = [model.joints[i].nq == 2 for i in range(1, model.njoints)]
    assert continuous == [True, False, False, True, False, True]
    for i, free in enumerate(continuous):
        if free:
            assert (kinova.lower[i], kinova.upper[i]) == (-math.inf, math.inf), i
        else:
            assert math.isfinite(kinova.lower[i]) and math.isfinite(kinova.upper[i]), i
    theta = np.array([0.1, 2.9, 1.3, 0.4, 2.0, -0.3])
    np.testing.assert_allclose(
        kinova.configuration(theta),
        pin.integrate(model, pin.neutral(model), theta),
        rtol=0,
        atol=4 * np.finfo(float).eps,
    )
    s = recede.Reference.sine(kinova, duration=0.05).sample(kinova)
    assert s["q"].shape == (11, 9) and s["theta"].shape == (11, 6)
    for k in range(11):
        np.testing.assert_allclose(
            s["q"][k], kinova.configuration(s["theta"][k]), rtol=0, atol=4 * np.finfo(float).eps
        )


def test_a_user_registry_adds_robots(tmp_path, monkeypatch):
    """`$RECEDE_REGISTRY` names a registry file merged over the built-in one, as for the
    command line: its robot is listed and loads by name, its URDF relative to the file."""
    (tmp_path / "urdf").mkdir()
    (tmp_path / "urdf" / "myarm.urdf").write_text(
        (REPO / "robots" / "planar_2link.urdf").read_text()
    )
    registry = tmp_path / "robots.toml"
    registry.write_text(
        '[[robot]]\nname = "myarm"\ndescription = "mine"\nsource = "project"\n'
        'urdf = "urdf/myarm.urdf"\nhome = [0.2, 0.4]\n'
        "reference = { amplitude = 0.1, frequency = 1.0 }\n"
    )
    monkeypatch.setenv("RECEDE_REGISTRY", str(registry))
    assert recede.robots()[-1] == "myarm"
    assert "panda" in recede.robots()
    arm = recede.Robot("myarm")
    assert (arm.name, arm.nv) == ("myarm", 2)
    np.testing.assert_array_equal(arm.home, [0.2, 0.4])
    registry.write_text('[[robot]]\nname = "x"\n')
    with pytest.raises(ValueError, match="(?s)robots.toml.*missing field"):
        recede.Robot("x")
