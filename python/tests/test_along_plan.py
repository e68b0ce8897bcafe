"""Linearization along the plan from Python: `recede.track(linearize=..., reference="step",
push=...)` and `Tracker(linearize=...)` with `prepare()`, and the errors of their settings."""

import numpy as np
from conftest import raises_error

import recede


def test_track_runs_the_step_reference_and_a_push_along_the_plan(planar):
    out = recede.track(
        planar,
        duration=0.5,
        linearize="rti",
        reference="step",
        amplitude=0.2,
        step_time=0.05,
        push=["joint1=0.05@0.2", "joint2=-0.05@0.3"],
    )
    s = out["summary"]
    assert s["completed"] is True, s["stopped"]
    assert s["settings"]["linearization"] == {"mode": "rti"}
    assert s["settings"]["reference"] == "step"
    assert [p["joint"] for p in s["settings"]["pushes"]] == ["joint1", "joint2"]
    # One QP per step after the first, which iterates from the nominal.
    assert s["sqp_iterations_median"] == 1
    assert s["closed_loop_cost"] > 0.0
    # The reference steps at 0.05 s and then rests at home + 0.2 rad (clipped per joint).
    q_ref = np.asarray(out["q_ref"])
    steps_before = round(0.05 / s["ts"])
    assert np.all(q_ref[:steps_before] == q_ref[0])
    assert np.all(q_ref[steps_before:] == q_ref[-1])
    assert np.abs(q_ref[-1] - q_ref[0]).max() > 0.1


def test_prepared_steps_give_the_torques_of_unprepared_ones(planar):
    reference = recede.Reference.sine(planar, duration=0.2)
    split = recede.Tracker(planar, reference, linearize="sqp", sqp_tolerance=1e-9, sqp_iterations=6)
    whole = recede.Tracker(planar, reference, linearize="sqp", sqp_tolerance=1e-9, sqp_iterations=6)
    q = reference.sample(planar)["q"][0] + 0.1
    v = np.zeros(planar.nv)
    for _ in range(10):
        split.prepare()
        u = split.step(q, v)
        assert np.array_equal(u, whole.step(q, v))
        assert 1 <= split.stats["sqp_iterations"] <= 6
    # Preparing past the reference is refused by step.
    while split.k < split.steps:
        split.step(q, v)
    raises_error(split.prepare, f"prepare step {split.steps}", "push_reference")


def test_bad_settings_name_themselves(planar):
    reference = recede.Reference.sine(planar, duration=0.1)
    raises_error(lambda: recede.Tracker(planar, reference, linearize="newton"), "linearize", "rti")
    raises_error(lambda: recede.Tracker(planar, reference, plan_defect="rk5"), "plan_defect", "rk4")
    raises_error(
        lambda: recede.Tracker(planar, reference, linearize="sqp", sqp_tolerance=0.0),
        "sqp tolerance",
    )
    raises_error(lambda: recede.track(planar, duration=0.1, push="joint1=1"), "push", "JOINT=")
    raises_error(lambda: recede.track(planar, duration=0.1, push="elbow=1@0.05"), "no joint `elbow`")
