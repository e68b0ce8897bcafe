"""Every bad input raises `recede.Error` (a `ValueError`) whose message names what is wrong.

All of them run in this one interpreter: none may take the process down (a panic that
crossed into Python, an abort in the Rust core); the last test checks that it is still
here and still works.
"""

import math

import numpy as np
import pytest
from conftest import raises_error

import recede

NAN, INF = math.nan, math.inf


@pytest.fixture(scope="module")
def ref(planar):
    return recede.Reference.sine(planar, duration=0.1)


@pytest.fixture()
def trk(planar, ref):
    return recede.Tracker(planar, ref)


def test_error_is_a_value_error():
    assert issubclass(recede.Error, ValueError)


# Robots and URDFs


def test_unknown_robot():
    raises_error(lambda: recede.Robot("no_such_arm"), "no_such_arm", "panda")


def test_missing_urdf(tmp_path):
    path = tmp_path / "missing.urdf"
    raises_error(lambda: recede.Robot.from_urdf(path), str(path), ("not found", "no such"))


MALFORMED = """<?xml version="1.0"?>
<robot name="broken">
  <link name="base"/>
  <joint name="j1" type="revolute">
    <parent link="base"/>
"""


def test_malformed_urdf(tmp_path):
    path = tmp_path / "broken.urdf"
    path.write_text(MALFORMED)
    raises_error(lambda: recede.Robot.from_urdf(path), ("malformed", "xml"), "line")


UNKNOWN_PARENT = """<?xml version="1.0"?>
<robot name="orphan">
  <link name="base"/>
  <link name="l1"/>
  <joint name="j1" type="revolute">
    <parent link="nowhere"/>
    <child link="l1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" velocity="1" effort="1"/>
  </joint>
</robot>
"""


def test_urdf_joint_with_unknown_link(tmp_path):
    path = tmp_path / "orphan.urdf"
    path.write_text(UNKNOWN_PARENT)
    raises_error(lambda: recede.Robot.from_urdf(path), "nowhere")


def test_lock_of_an_unknown_joint(panda):
    raises_error(
        lambda: recede.Robot.from_urdf(panda.urdf, lock=["panda_finger_joint1", "elbow"]),
        "elbow",
        "panda_joint1",
    )
    raises_error(lambda: recede.Robot.from_urdf(panda.urdf, lock={"elbow": 0.1}), "elbow")


def test_home_of_the_wrong_length(panda):
    lock = ["panda_finger_joint1", "panda_finger_joint2"]
    raises_error(
        lambda: recede.Robot.from_urdf(panda.urdf, lock=lock, home=[0.0] * 6), "home", "7", "6"
    )


# Shapes and values of arrays


def test_step_with_q_of_the_wrong_length(trk):
    raises_error(lambda: trk.step(np.zeros(3), np.zeros(2)), "q", "2", "3")
    assert trk.k == 0


def test_step_with_v_of_the_wrong_length(trk):
    raises_error(lambda: trk.step(np.zeros(2), np.zeros(5)), "v", "2", "5")
    assert trk.k == 0


def test_step_with_a_matrix(trk):
    raises_error(lambda: trk.step(np.zeros((2, 2)), np.zeros(2)), "q")


@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_step_with_non_finite_state(trk, bad):
    raises_error(lambda: trk.step([0.3, bad], [0.0, 0.0]), "q", ("finite", "nan", "inf"))
    raises_error(lambda: trk.step([0.3, 0.5], [bad, 0.0]), "v", ("finite", "nan", "inf"))
    assert trk.k == 0
    trk.step([0.3, 0.5], [0.0, 0.0])  # still works
    assert trk.k == 1


def test_one_dimensional_reference():
    raises_error(
        lambda: recede.Reference(np.zeros(5), ts=0.01),
        "q",
        ("dimension", "2-d", "2d", "shape", "(k"),
    )


def test_reference_v_of_another_length_than_q(planar):
    q = np.zeros((10, 2))
    raises_error(lambda: recede.Reference(q, v=np.zeros((9, 2)), ts=0.01), "v", "9", "10")
    raises_error(lambda: recede.Reference(q, a=np.zeros((11, 2)), ts=0.01), "a", "11")
    # Columns: q may hold configurations (nq) and v velocities (nv), so the check may wait
    # for the robot; it must come by the time the reference is used.
    wide = np.zeros((10, 3))
    for make in [
        lambda: recede.Reference(q, v=wide, ts=0.01).sample(planar),
        lambda: recede.Tracker(planar, recede.Reference(q, v=wide, ts=0.01)),
        lambda: recede.Tracker(planar, recede.Reference(q, a=wide, ts=0.01)),
    ]:
        raises_error(make, "3", "2")


def test_reference_with_one_sample():
    raises_error(lambda: recede.Reference(np.zeros((1, 2)), ts=0.01), ("sample", "row"))


@pytest.mark.parametrize("bad", [NAN, INF])
def test_non_finite_reference(bad):
    q = np.zeros((10, 2))
    q[4, 1] = bad
    raises_error(lambda: recede.Reference(q, ts=0.01), "q", ("finite", "nan", "inf"))
    v = np.zeros((10, 2))
    v[3, 0] = bad
    raises_error(
        lambda: recede.Reference(np.zeros((10, 2)), v=v, ts=0.01), "v", ("finite", "nan", "inf")
    )


def test_reference_of_another_robot(panda, ref):
    # 2-joint samples for the 7-joint Panda; a sine made for another robot names it.
    samples = recede.Reference(np.full((5, 2), 0.1), ts=0.005)
    raises_error(lambda: recede.Tracker(panda, samples), "7", "2")
    raises_error(lambda: recede.Tracker(panda, ref), "made for", "panda")


def test_push_reference_of_the_wrong_length(trk):
    raises_error(lambda: trk.push_reference(np.zeros(3)), "3", "2")
    raises_error(lambda: trk.push_reference([0.3, NAN]), ("finite", "nan"))


def test_linearize_with_bad_points(panda):
    raises_error(lambda: recede.linearize(panda, q=np.zeros(6)), "q", "7", "6")
    raises_error(lambda: recede.linearize(panda, v=[NAN] * 7), "v", ("finite", "nan"))
    raises_error(lambda: recede.linearize(panda, ts=0.0), "ts")


# Settings


@pytest.mark.parametrize(
    "weights, needle",
    [
        ({"torque": 0.0}, "torque"),
        ({"torque": -50.0}, "torque"),
        ({"position": -1.0}, "position"),
        ({"velocity": -1.0}, "velocity"),
        ({"position": [1e4, NAN]}, "position"),
        ({"torque": [50.0, 50.0, 50.0]}, "torque"),
        ({"stiffness": 1.0}, "stiffness"),
    ],
)
def test_bad_weights(planar, ref, weights, needle):
    raises_error(lambda: recede.Tracker(planar, ref, weights=weights), needle)


def test_zero_position_and_velocity_weights_are_allowed(planar, ref):
    # The rule is >= 0 for these two (> 0 for the torque weight): a joint may go unweighted.
    for weights in [{"velocity": 0.0}, {"position": [1e4, 0.0]}]:
        trk = recede.Tracker(planar, ref, weights=weights)
        assert np.all(np.isfinite(trk.step(planar.home, [0.0, 0.0])))


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"constraints": "soft"}, "soft"),
        ({"solver": "qr"}, "qr"),
        ({"terminal": "lqr"}, "lqr"),
        ({"first_stage": "both"}, "both"),
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2001}, "horizon"),
        ({"ts": 0.0}, "ts"),
        ({"ts": -0.005}, "ts"),
        ({"ts": NAN}, "ts"),
        ({"substeps": 0}, "substeps"),
        ({"substeps": 1001}, "substeps"),
        ({"limit_margin": 0.5}, "margin"),
        ({"torque_rate": -1.0}, ("torque rate", "torque_rate")),
    ],
)
def test_bad_tracker_settings(planar, ref, kwargs, needle):
    raises_error(lambda: recede.Tracker(planar, ref, **kwargs), needle)


def test_step_past_the_end_of_the_reference(planar):
    ref = recede.Reference(np.array([[0.3, 0.5], [0.3, 0.5], [0.3, 0.5]]), ts=0.005)
    trk = recede.Tracker(planar, ref)
    steps = trk.steps
    for _ in range(steps):
        trk.step([0.3, 0.5], [0.0, 0.0])
    raises_error(lambda: trk.step([0.3, 0.5], [0.0, 0.0]), str(steps), ("reference", "steps"))
    assert trk.k == steps


def test_set_reference_from_a_past_step(trk, ref):
    trk.step([0.3, 0.5], [0.0, 0.0])
    trk.step([0.3, 0.5], [0.0, 0.0])
    raises_error(lambda: trk.set_reference(ref, from_step=1), "1")


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"durration": 1.0}, "durration"),
        ({"duration": -1.0}, "duration"),
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2001}, "horizon"),
        ({"ts": 0.0}, "ts"),
        ({"solver": "qr"}, "qr"),
        ({"constraints": "soft"}, "soft"),
        ({"terminal": "lqr"}, "lqr"),
        ({"reference": "square"}, "square"),
        ({"w_torque": 0.0}, "torque"),
        ({"mismatch": 0.0}, "mismatch"),
        ({"damping": -1.0}, "damping"),
        ({"friction": float("nan")}, "friction"),
        ({"armature": 2e4}, "armature"),
        ({"encoder_resolution": 2.0}, "encoder resolution"),
        ({"encoder_noise": -1e-3}, "encoder noise"),
        ({"encoder_noise": 20.0}, "encoder noise"),
        ({"bias": float("nan")}, "bias"),
        ({"disturbance": 2e6}, "bias"),
        ({"bias": 0.1, "disturbance": 0.1}, "bias and disturbance"),
        ({"delay": "yes"}, "delay"),
    ],
)
def test_bad_track_keywords(planar, kwargs, needle):
    raises_error(lambda: recede.track(planar, **kwargs), needle)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"foo": 1}, "foo"),
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2001}, "horizon"),
        ({"ts": 0.0}, "ts"),
        ({"ts": -0.02}, "ts"),
        ({"r": 0.0}, "input weight"),
        ({"q": [10.0]}, "q"),
        ({"x0": [0.5, 0.0, 1.0]}, "x0"),
        ({"terminal": "lqr"}, "lqr"),
        ({"inertia": 0.0}, "inertia"),
    ],
)
def test_bad_lesson_settings(kwargs, needle):
    raises_error(lambda: recede.lesson(**kwargs), needle)


def test_the_interpreter_survived_everything_above(planar):
    # Same process as every test above: recede still loads robots and steps trackers.
    ref = recede.Reference.sine(planar, duration=0.05)
    trk = recede.Tracker(planar, ref)
    u = trk.step(planar.home, [0.0, 0.0])
    assert np.all(np.isfinite(u)) and trk.k == 1


def test_negative_counts_are_recede_errors(planar):
    ref = recede.Reference.sine(planar, duration=0.2)
    for call, what in (
        (lambda: recede.Tracker(planar, ref, horizon=-1), "horizon = -1"),
        (lambda: recede.Tracker(planar, ref, substeps=-2), "substeps = -2"),
        (lambda: recede.linearize_trajectory(planar, ref, substeps=-1), "substeps = -1"),
        (lambda: ref.sample(planar, nodes=-3), "nodes = -3"),
        (
            lambda: recede.Tracker(planar, ref, constraints="none").set_reference(
                ref, from_step=-1
            ),
            "from_step = -1",
        ),
    ):
        with pytest.raises(recede.Error, match=what):
            call()


def test_a_sine_made_for_one_robot_is_refused_on_another(planar):
    pendulum = recede.Robot("double_pendulum")
    assert pendulum.nv == planar.nv
    with pytest.raises(recede.Error, match="made for double_pendulum .* Reference.sine"):
        recede.Tracker(planar, recede.Reference.sine(pendulum, duration=0.2))


def test_a_pushed_sample_beyond_the_limits_is_refused(planar):
    hold = np.array([[0.3, 0.5]] * 21)
    trk = recede.Tracker(planar, recede.Reference(hold, ts=0.005), constraints="none")
    steps = trk.steps
    with pytest.raises(recede.Error, match="push_reference: .*leaves the robot's limits"):
        trk.push_reference(np.array([3.0, 3.0]))  # 540 rad/s from the last sample
    assert trk.steps == steps
    trk.push_reference(np.array([0.3001, 0.5]))
    assert trk.steps == steps + 1


def test_a_solver_with_limits_warns_that_the_qp_solves(planar):
    with pytest.warns(UserWarning, match='solver applies to constraints="none"'):
        recede.Tracker(planar, recede.Reference.sine(planar, duration=0.2), solver="riccati")
