"""`Tracker.step` in a loop written here, against a plant written here (Pinocchio ABA +
classic RK4), reproduces `recede track`'s closed loop as its track.csv records it.

The plant mirrors `recede_robot::simulate::rk4_step` operation by operation (the same
`pin.aba`, `q` advanced by `pin.integrate`, which is `q + dq` on revolute joints as recede's
native `integrate`, and the same order of the sums), and the initial state is that of
`run_tracking_until`: `q0 = q*(0) ⊕ offset` on every joint, `v0 = v*(0)`. The two loops then
do the same arithmetic, so the trajectories agree to what track.csv resolves: it prints 13
significant digits (`{:.12e}`), and every entry must lie within half a unit of its last
digit (plus one ulp for reading it back). Any difference in the controller or the plant
shows far above that after a few steps of a 100-step run.
"""

import numpy as np
import pinocchio as pin
import pytest
from conftest import assert_matches_csv, raises_error, rk4_step

import recede

DURATION = 0.5
OFFSET = 0.05  # recede track's default --offset
SUBSTEPS = 4  # recede track's default --substeps

SCENARIOS = {
    # name: (flags of recede track beyond --robot/--duration, keywords of recede.Tracker)
    "qp": ([], {}),
    "riccati": (
        ["--constraints", "none", "--solver", "riccati"],
        {"constraints": "none", "solver": "riccati"},
    ),
    # The other settings through their keywords: terminal weight, per-joint weights, the
    # first stage, the horizon, the limits' margin.
    "settings": (
        (
            "--terminal dare --w-position 5000 --w-velocity 10 --w-torque 20,20,20,20,40,40,40"
            " --first-stage nominal --horizon 15 --limit-margin 0.05"
        ).split(),
        {
            "terminal": "dare",
            "weights": {"position": 5000.0, "velocity": 10.0, "torque": [20.0] * 4 + [40.0] * 3},
            "first_stage": "nominal",
            "horizon": 15,
            "limit_margin": 0.05,
        },
    ),
    # The stages prepared on a second thread (its own Pinocchio data, so it needs the GIL
    # that `step` releases): the same moves.
    "riccati-prefetch": (
        ["--constraints", "none", "--solver", "riccati", "--prefetch"],
        {"constraints": "none", "solver": "riccati", "prefetch": True},
    ),
    # Linearized along the plan: RTI (the loop calls `prepare()` before each measurement,
    # which `recede track` leaves to the step: the same moves) and SQP.
    "rti": (["--linearize", "rti"], {"linearize": "rti"}),
    # Along the plan with a second thread that discretizes while the step linearizes.
    "rti-prefetch": (
        ["--linearize", "rti", "--prefetch"],
        {"linearize": "rti", "prefetch": True},
    ),
    "sqp": (
        ["--linearize", "sqp", "--sqp-tolerance", "1e-7", "--sqp-iterations", "8"],
        {"linearize": "sqp", "sqp_tolerance": 1e-7, "sqp_iterations": 8},
    ),
    "sqp-rk4": (
        ["--linearize", "sqp", "--plan-defect", "rk4", "--sqp-iterations", "4"],
        {"linearize": "sqp", "plan_defect": "rk4", "sqp_iterations": 4},
    ),
}


def run_python_loop(robot, model, data, tracker_kwargs, steps, late=False):
    reference = recede.Reference.sine(robot, duration=DURATION)
    tracker = recede.Tracker(robot, reference, **tracker_kwargs)
    ts = tracker.ts
    nominal = reference.sample(robot)
    q = pin.integrate(model, nominal["q"][0], np.full(model.nv, OFFSET))
    v = nominal["v"][0].copy()
    log = {"t": [], "q": [], "q_ref": [], "v": [], "v_ref": [], "u": [], "stats": []}
    for k in range(steps):
        assert tracker.k == k
        # What recede track logs as the joint position: q*(k) + (q ⊖ q*(k)).
        log["t"].append(k * ts)
        log["q"].append(nominal["theta"][k] + pin.difference(model, nominal["q"][k], q))
        log["q_ref"].append(nominal["theta"][k])
        log["v"].append(v.copy())
        log["v_ref"].append(nominal["v"][k])
        if tracker_kwargs.get("linearize") == "rti":
            tracker.prepare()
        u = np.asarray(tracker.step(q, v), dtype=float)
        assert u.shape == (model.nv,)
        log["u"].append(u)
        log["stats"].append(dict(tracker.stats))
        # `late`: the plant applies each torque a period late (the first also in period 0).
        applied = log["u"][-2] if late and k > 0 else u
        q, v = rk4_step(model, data, q, v, applied, ts, SUBSTEPS)
    return tracker, log


def test_pinocchio_model_has_recedes_joint_order(panda, panda_pin):
    model, _ = panda_pin
    assert list(model.names)[1:] == list(panda.joint_names)
    assert (model.nq, model.nv) == (panda.nq, panda.nv) == (7, 7)


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_python_loop_equals_recede_track(scenario, panda, panda_pin, cli_track):
    flags, kwargs = SCENARIOS[scenario]
    columns, summary = cli_track("--robot", "panda", "--duration", DURATION, *flags)
    model, data = panda_pin
    steps = summary["steps"]
    assert steps == round(DURATION / 0.005) == len(columns["t"])
    assert summary["completed"] is True
    names = panda.joint_names
    assert summary["joint_names"] == list(names)
    tracker, log = run_python_loop(panda, model, data, kwargs, steps)

    # A loop that does something: the 0.05 rad offset is worked off to below 1e-4 rad
    # (recede track ends this run at 1.7e-5 rad).
    error = [np.abs(q - r).max() for q, r in zip(log["q"], log["q_ref"])]
    assert error[0] == pytest.approx(OFFSET, rel=1e-12)
    assert error[-1] < 1e-4

    assert_matches_csv(log["t"], columns["t"], "t")
    for series in ["q", "q_ref", "v", "v_ref", "u"]:
        values = np.array(log[series])
        assert values.shape == (steps, len(names))
        for j, name in enumerate(names):
            column = f"{series}_{name}"
            assert column in columns, f"track.csv has no column {column}"
            assert_matches_csv(values[:, j], columns[column], column)

    # The controller did the same thing at every step: the QP's status, what was applied
    # and its iterations, as track.csv lists them.
    if kwargs.get("constraints", "urdf") == "urdf":
        for k, stats in enumerate(log["stats"]):
            assert stats["k"] == k
            assert stats["status"] == columns["qp_status"][k], k
            assert stats["applied"] == columns["applied"][k], k
            assert stats["iterations"] == int(columns["qp_iterations"][k]), k
            assert stats["sqp_iterations"] == int(columns["sqp_iterations"][k]), k
    else:
        assert set(columns["qp_status"]) == {"unconstrained"}
        assert [s["k"] for s in log["stats"]] == list(range(steps))
        assert [s["status"] for s in log["stats"]] == columns["qp_status"]
        assert [s["applied"] for s in log["stats"]] == columns["applied"]
        assert {s["solver"] for s in log["stats"]} == {"riccati"}
    if kwargs.get("prefetch") and kwargs.get("linearize", "nominal") != "nominal":
        # Along the plan the thread discretizes every stage: the step linearizes only.
        assert all(s["linearize_us"] > 0.0 and s["zoh_us"] == 0.0 for s in log["stats"])
    elif kwargs.get("prefetch"):
        # The thread did prepare stages: a step whose stage came from it spends nothing on
        # linearization and ZOH itself (it falls back on its own only when the thread is
        # more than 100 ms late).
        delivered = [s["linearize_us"] == 0.0 and s["zoh_us"] == 0.0 for s in log["stats"]]
        assert sum(delivered) >= steps // 2, f"{sum(delivered)} of {steps} stages from the thread"


def test_python_loop_with_a_known_delay_equals_recede_track(panda, panda_pin, cli_track):
    # model_delay: the loop applies each torque a period late and the tracker knows it, as
    # `recede track --model-delay`; offset-free on a heavier plant in the CLI is the same
    # code, so the exact model is enough here.
    columns, summary = cli_track("--robot", "panda", "--duration", DURATION, "--model-delay")
    model, data = panda_pin
    steps = summary["steps"]
    assert summary["settings"]["model_delay"] is True and summary["settings"]["delay"] is True
    tracker, log = run_python_loop(panda, model, data, {"model_delay": True}, steps, late=True)
    for series in ["q", "v", "u"]:
        values = np.array(log[series])
        for j, name in enumerate(panda.joint_names):
            column = f"{series}_{name}"
            assert_matches_csv(values[:, j], columns[column], column)
    # The first step sends the reference's own torque: the plant holds it for two periods.
    nominal = recede.Reference.sine(panda, duration=DURATION).sample(panda)
    tau_star = pin.rnea(model, data, nominal["q"][0], nominal["v"][0], nominal["a"][0])
    np.testing.assert_allclose(log["u"][0], tau_star, rtol=0, atol=1e-9)
    assert [s["k"] for s in log["stats"]] == list(range(steps))
    assert log["stats"][0]["status"] == columns["qp_status"][0] == "nominal"
    assert [s["status"] for s in log["stats"][1:]] == columns["qp_status"][1:]
    error = [np.abs(q - r).max() for q, r in zip(log["q"], log["q_ref"])]
    assert error[-1] < 1e-4
    # As many steps as the reference's duration gives (step k plans from node k + 1, which
    # the N + 1 nodes past the last step cover).
    assert tracker.steps == steps
    reference = recede.Reference.sine(panda, duration=DURATION)
    # The first step plans nothing; the next plans period 2 on, from the predicted state.
    delayed = recede.Tracker(panda, reference, model_delay=True, constraints="none")
    nodes = reference.sample(panda)
    delayed.step(nodes["q"][0], nodes["v"][0])
    raises_error(lambda: delayed.prediction, "first step of a delayed loop")
    delayed.step(nodes["q"][1], nodes["v"][1])
    np.testing.assert_allclose(delayed.prediction["t"][0], 3 * delayed.ts, rtol=1e-12)
    # Step 1 planned from node 2: by default a new reference takes over from node 3, which
    # every stage of the window (2 … 21) uses; from node 2 on is refused.
    assert delayed.set_reference(reference) == 20
    raises_error(lambda: delayed.set_reference(reference, from_step=2), "last step")
    raises_error(
        lambda: recede.Tracker(panda, reference, model_delay=True, linearize="rti"), "model delay"
    )


def test_tracker_runs_the_steps_of_recede_track(panda, cli_track):
    # A reference of duration T: round(T / ts) steps, as `recede track --duration T`; the
    # step after the last is refused.
    _, summary = cli_track("--robot", "panda", "--duration", 0.1)
    reference = recede.Reference.sine(panda, duration=0.1)
    tracker = recede.Tracker(panda, reference)
    assert tracker.steps == summary["steps"] == 20


def test_track_in_process_equals_recede_track(panda, cli_track):
    # recede.track is the same run as the CLI: the logged series to the CSV's digits, and
    # summary.json's figures exactly, but for the timings.
    columns, summary = cli_track("--robot", "panda", "--duration", DURATION)
    out = recede.track(panda, duration=DURATION)
    steps = summary["steps"]
    assert np.shape(out["t"]) == np.shape(out["step_us"]) == (steps,)
    assert_matches_csv(out["t"], columns["t"], "t")
    for series in ["q", "q_ref", "v", "u"]:
        assert np.shape(out[series]) == (steps, 7), series
        for j, name in enumerate(panda.joint_names):
            assert_matches_csv(out[series][:, j], columns[f"{series}_{name}"], f"{series}_{name}")
    got = out["summary"]
    # `scenario` holds the CLI's flags (the keywords here); the stamp differs in its time.
    assert sorted(got) == sorted(set(summary) - {"scenario"})
    assert got["recede"]["version"] == summary["recede"]["version"]
    assert got["recede"]["commit"] == summary["recede"]["commit"]
    timings = {key for key in summary if key.endswith("_us")} | {"recede", "scenario"}
    assert "step_time_us" in timings
    for key in summary:
        if key not in timings:
            assert got[key] == summary[key], key


def test_track_takes_the_plant_effects_of_the_cli(planar, cli_json):
    # The keywords are the flags: the same run, the same summary figures.
    effects = {"damping": 0.2, "friction": 0.1, "armature": 0.05, "encoder_resolution": 1e-4}
    run = recede.track(planar, duration=1.5, **effects)
    flags = [x for key, value in effects.items() for x in (f"--{key.replace('_', '-')}", value)]
    cli = cli_json("track", "--robot", "planar_2link", "--duration", 1.5, *flags, "--json")
    summary = run["summary"]
    for key, value in effects.items():
        assert summary["settings"][key] == value == cli["settings"][key]
    assert summary["max_tracking_error_rad"] == cli["max_tracking_error_rad"]
    plain = recede.track(planar, duration=1.5)["summary"]
    assert summary["max_tracking_error_rad"] != plain["max_tracking_error_rad"]


def test_track_takes_the_encoder_noise_delay_and_bias_of_the_cli(planar, cli_json):
    # encoder_noise, delay and bias are the flags --encoder-noise, --delay and --bias.
    effects = {"encoder_noise": 1e-4, "bias": 0.3}
    run = recede.track(planar, duration=1.5, delay=True, **effects)
    flags = [x for key, value in effects.items() for x in (f"--{key.replace('_', '-')}", value)]
    cli = cli_json(
        "track", "--robot", "planar_2link", "--duration", 1.5, *flags, "--delay", "--json"
    )
    summary = run["summary"]
    assert summary["settings"]["encoder_noise"] == 1e-4 == cli["settings"]["encoder_noise"]
    assert summary["settings"]["disturbance"] == 0.3 == cli["settings"]["disturbance"]
    assert summary["settings"]["delay"] is True and cli["settings"]["delay"] is True
    assert summary["max_tracking_error_rad"] == cli["max_tracking_error_rad"]
    # model_delay is --model-delay: the delay known, and the plant's too.
    known = recede.track(planar, duration=1.5, model_delay=True)["summary"]
    cli = cli_json("track", "--robot", "planar_2link", "--duration", 1.5, "--model-delay", "--json")
    assert known["settings"]["model_delay"] is True and known["settings"]["delay"] is True
    assert known["max_tracking_error_rad"] == cli["max_tracking_error_rad"]
    assert known["max_tracking_error_rad"] < 0.1 * summary["max_tracking_error_rad"]


def test_track_bias_is_disturbance_and_zero_encoder_noise_changes_nothing(planar):
    noisy = {"duration": 1.5, "noise": 1e-4, "random_disturbance": 0.05}
    by_bias = recede.track(planar, bias=-0.4, **noisy)
    by_disturbance = recede.track(planar, disturbance=-0.4, **noisy)
    plain = recede.track(planar, **noisy)
    zero = recede.track(planar, encoder_noise=0.0, **noisy)
    for key in ("q", "v", "u"):
        np.testing.assert_array_equal(by_bias[key], by_disturbance[key])
        np.testing.assert_array_equal(zero[key], plain[key])
    assert not np.array_equal(by_bias["q"], plain["q"])


def test_track_delay_makes_tracking_worse(planar):
    # The direction, on the planar arm: the same controller, a plant one period late.
    plain = recede.track(planar, duration=1.5)["summary"]
    delayed = recede.track(planar, duration=1.5, delay=True)["summary"]
    assert delayed["completed"] and plain["completed"]
    assert delayed["max_tracking_error_rad"] > plain["max_tracking_error_rad"]
