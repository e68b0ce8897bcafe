"""References: built from arrays or as the sine / minimum-jerk of `recede track`, replaced
mid-run (`set_reference`), streamed (`push_reference`), and a tracker's `steps`, `k` and
`reset`.

The closed loops run the planar 2-link arm (closed-form dynamics in recede, a Pinocchio
RK4 plant here) at Ts = 10 ms with N = 10, started 0.02 rad off the reference. Where two
trackers must make the same moves, they are stepped at the same measured states and their
moves compared bit for bit.
"""

import math

import numpy as np
import pytest
from conftest import Plant

import recede

TS = 0.01
N = 10
EPS = np.finfo(float).eps
UNCONSTRAINED = [
    {"constraints": "none", "solver": "riccati"},
    {"constraints": "none", "solver": "condensed"},
]


def ids(configs):
    return ["-".join(str(v) for v in c.values()) or "urdf" for c in configs]


def sine_nodes(robot, center_shift, amplitude, frequency, duration):
    """Nodes (theta, v, a) every TS of a sine reference, moved by `center_shift`."""
    s = recede.Reference.sine(robot, amplitude, frequency, duration=duration, ts=TS).sample(robot)
    return {"theta": s["theta"] + center_shift, "v": s["v"], "a": s["a"]}


def reference(nodes, sl=slice(None)):
    return recede.Reference(nodes["theta"][sl], v=nodes["v"][sl], a=nodes["a"][sl], ts=TS)


def splice(first, second, at):
    """`first` up to node `at`, then `second` from its node 0."""
    return {key: np.concatenate([first[key][:at], second[key]]) for key in first}


@pytest.fixture(scope="module")
def first(planar):
    return sine_nodes(planar, 0.0, 0.4, 0.7, 0.8)  # 81 nodes


@pytest.fixture(scope="module")
def second(planar):
    return sine_nodes(planar, np.array([-0.2, 0.3]), 0.2, 1.1, 0.55)  # 56 nodes


def tracker(robot, ref, **kwargs):
    return recede.Tracker(robot, ref, ts=TS, horizon=N, **kwargs)


def plant_at(model, nodes):
    return Plant(model, nodes["theta"][0] + 0.02, nodes["v"][0], TS)


def closed_loop(trk, plant, steps, before=None):
    moves = []
    for k in range(steps):
        if before is not None:
            before(k)
        u = np.array(trk.step(plant.q, plant.v))
        moves.append(u)
        plant.step(u)
    return moves


def assert_same_moves(got, want, what):
    assert len(got) == len(want), what
    for k, (g, w) in enumerate(zip(got, want)):
        assert np.array_equal(
            g, w
        ), f"{what}: step {k}: {g.tolist()} != {w.tolist()} (diff {g - w})"


@pytest.mark.parametrize("config", UNCONSTRAINED + [{}], ids=ids(UNCONSTRAINED + [{}]))
def test_replaced_ahead_of_the_horizon_is_the_loop_on_the_spliced_reference(
    config, planar, planar_pin, first, second
):
    # Replaced before step 10 from node 25 on: step 9's window (nodes 9 … 19) has not reached
    # the new part, so no stage is prepared again, and every move is that of a tracker built
    # from the start on the spliced reference (also with the limits in a QP, whose warm
    # start is the same plan in both runs).
    at, when = 25, 10
    spliced = splice(first, second, at)
    want = closed_loop(
        tracker(planar, reference(spliced), **config), plant_at(planar_pin, first), 80
    )

    trk = tracker(planar, reference(first), **config)
    replaced, steps = [], []

    def before(k):
        if k == when:
            replaced.append(trk.set_reference(reference(second), from_step=at))
            steps.append(trk.steps)
            assert trk.k == when

    got = closed_loop(trk, plant_at(planar_pin, first), 80, before)
    assert replaced == [0]
    assert_same_moves(got, want, "replaced ahead")
    # 25 nodes of the first reference, then the second's 0.55 s: 25 + 55 steps.
    assert steps == [at + 55]


@pytest.mark.parametrize("config", UNCONSTRAINED, ids=ids(UNCONSTRAINED))
@pytest.mark.parametrize("at", [None, 25])
def test_replaced_inside_the_horizon_gives_a_fresh_trackers_moves(
    config, at, planar, planar_pin, first, second
):
    # Replaced before step 20 from node `at` (default: the next step, 20) on. The window as
    # step 19 left it holds stages 19 … 28 (stage j uses nodes j and j + 1): those with a node
    # >= at are prepared again, 10 from node 20, 5 from node 25. From step `at` on every
    # node of the window is new, and the moves are those of a tracker built on the new
    # reference and started at that step (the new reference's t = 0), at the same states.
    when = 20
    start = when if at is None else at
    trk = tracker(planar, reference(first), **config)
    fresh = tracker(planar, reference(second), **config)
    plant = plant_at(planar_pin, first)
    for k in range(when + 40):
        if k == when:
            count = (
                trk.set_reference(reference(second))
                if at is None
                else trk.set_reference(reference(second), from_step=at)
            )
            assert count == when + N - start, "stages prepared again"
            assert trk.steps - start == fresh.steps
            assert trk.k == when
        u = np.array(trk.step(plant.q, plant.v))
        if k >= start:
            assert fresh.k == k - start
            want = np.array(fresh.step(plant.q, plant.v))
            assert np.array_equal(u, want), f"step {k}: {u.tolist()} != {want.tolist()}"
        plant.step(u)


@pytest.mark.parametrize("config", [UNCONSTRAINED[0], {}], ids=ids([UNCONSTRAINED[0], {}]))
def test_a_streamed_reference_gives_the_loop_of_the_whole_one(config, planar, planar_pin, first):
    # The tracker starts with N + 1 samples (N steps) and gets one more before each later
    # step, so its window always holds the nodes the whole reference gives it.
    nodes = len(first["theta"])
    whole = tracker(planar, reference(first), **config)
    want = closed_loop(whole, plant_at(planar_pin, first), nodes - 1)

    trk = tracker(planar, reference(first, slice(0, N + 1)), **config)
    steps = [trk.steps]

    def before(k):
        j = k + N
        if k > 0 and j < nodes:
            trk.push_reference(first["theta"][j], v=first["v"][j], a=first["a"][j])
            steps.append(trk.steps)

    got = closed_loop(trk, plant_at(planar_pin, first), nodes - 1, before)
    assert_same_moves(got, want, "streamed")
    # N steps on N + 1 samples, one more per sample pushed, as many as the whole in the end.
    assert steps == list(range(N, nodes))
    assert whole.steps == nodes - 1


def test_pushed_samples_default_to_backward_differences(planar, planar_pin, first):
    # Without v and a, a pushed sample j gets v_j = (q_j - q_{j-1}) / ts and
    # a_j = (v_j - v_{j-1}) / ts, v_{j-1} that of the sample before. Both streams push the
    # first sample with its v and a, then one stream leaves them out and the other gives
    # those differences: the same moves up to rounding (the division may be written another
    # way, an ulp per node, which the loop carries at ~1e-13 of the torque). Another reading
    # of "backward difference" (a second difference of q, a = 0) differs by O(a) at the
    # second push, 1e-2 of the torque or more.
    nodes = 40
    start = reference(first, slice(0, N + 1))
    streams = [tracker(planar, start, **UNCONSTRAINED[0]) for _ in range(2)]
    # Never fed: the pushes must change the moves, or the comparison says nothing.
    unfed = tracker(planar, start, **UNCONSTRAINED[0])
    differs = []
    plant = plant_at(planar_pin, first)
    v_prev = None
    for k in range(nodes - N - 1):
        j = k + N
        q_j = first["theta"][j]
        if k == 1:
            for s in streams:
                s.push_reference(q_j, v=first["v"][j], a=first["a"][j])
            v_prev = first["v"][j]
        elif k > 1:
            v_j = (q_j - first["theta"][j - 1]) / TS
            a_j = (v_j - v_prev) / TS
            streams[0].push_reference(q_j)
            streams[1].push_reference(q_j, v=v_j, a=a_j)
            v_prev = v_j
        u0 = np.array(streams[0].step(plant.q, plant.v))
        u1 = np.array(streams[1].step(plant.q, plant.v))
        if k < unfed.steps:
            differs.append(not np.allclose(np.array(unfed.step(plant.q, plant.v)), u1))
        np.testing.assert_allclose(
            u0, u1, rtol=1e-9, atol=1e-9 * np.abs(u1).max(), err_msg=f"step {k}"
        )
        plant.step(u1)
    assert any(differs), "the pushed samples changed no move within the first N steps"


def test_reference_from_samples(planar):
    t = np.arange(11) * TS
    q = np.stack([0.3 + 0.2 * np.sin(3.0 * t), 0.5 - 0.1 * np.cos(2.0 * t)], axis=1)
    ref = recede.Reference(q, ts=TS)
    assert ref.kind == "samples"
    assert ref.ts == TS
    assert ref.duration == 10 * TS
    s = ref.sample(planar)
    assert sorted(s) == ["a", "q", "t", "theta", "v"]
    for key in ["theta", "q", "v", "a"]:
        assert s[key].shape == (11, 2), key
        assert s[key].dtype == np.float64
    assert np.array_equal(s["t"], np.arange(11) * TS)
    # The spline runs through the samples (a polynomial evaluated at a knot: a few roundings).
    np.testing.assert_allclose(s["theta"], q, rtol=0, atol=4 * EPS)
    assert np.array_equal(s["q"], s["theta"])  # revolute joints: q = theta
    # Natural ends: no curvature at the first and last sample.
    scale = np.abs(q).max() / TS**2 * EPS
    assert np.abs(s["a"][0]).max() <= 16 * scale and np.abs(s["a"][-1]).max() <= 16 * scale
    # Inside, the spline's derivatives approach the sampled function's (a coarse check of
    # sign and size: 0.6 cos(3t) and 0.2 sin(2t)).
    np.testing.assert_allclose(s["v"][5], [0.6 * math.cos(0.15), 0.2 * math.sin(0.1)], rtol=1e-2)
    # Finer sampling: the old nodes keep their values.
    fine = ref.sample(planar, ts=TS / 2)
    assert fine["theta"].shape == (21, 2)
    np.testing.assert_allclose(fine["theta"][::2], q, rtol=0, atol=4 * EPS)
    # Past the last sample the path holds it at rest.
    held = ref.sample(planar, nodes=15)
    assert held["theta"].shape == (15, 2)
    np.testing.assert_allclose(held["theta"][11:], np.tile(q[-1], (4, 1)), rtol=0, atol=4 * EPS)
    assert np.all(held["v"][11:] == 0.0) and np.all(held["a"][11:] == 0.0)
    # A tracker runs round(T / ts) steps on it.
    assert tracker(planar, ref).steps == 10


def test_a_linear_reference_is_its_own_spline(planar):
    # Samples on a line: the natural spline is that line, v its slope, a zero (up to the
    # rounding of second differences, eps |q| / ts² each). The end samples: see
    # test_the_end_samples_are_not_held_at_rest.
    t = np.arange(21) * TS
    slope = np.array([0.7, -0.4])
    q = np.array([0.3, 0.5]) + np.outer(t, slope)
    s = recede.Reference(q, ts=TS).sample(planar)
    np.testing.assert_allclose(s["v"][1:-1], np.tile(slope, (19, 1)), rtol=0, atol=64 * EPS / TS)
    assert np.abs(s["a"]).max() <= 64 * EPS / TS**2


def test_given_velocities_and_accelerations_are_kept(planar, first):
    # At the samples, the given v and a (interpolated linearly between them: at a sample,
    # that sample's). The end samples: see test_the_end_samples_are_not_held_at_rest.
    sl = slice(0, 31)
    inner = slice(1, 30)
    s = reference(first, sl).sample(planar)
    np.testing.assert_allclose(s["theta"], first["theta"][sl], rtol=0, atol=4 * EPS)
    assert np.array_equal(s["v"][inner], first["v"][inner])
    assert np.array_equal(s["a"][inner], first["a"][inner])
    # v alone: kept; a then comes from the path and is finite.
    only_v = recede.Reference(first["theta"][sl], v=first["v"][sl], ts=TS).sample(planar)
    assert np.array_equal(only_v["v"][inner], first["v"][inner])
    assert np.all(np.isfinite(only_v["a"]))
    assert only_v["a"].shape == (31, 2)
    # a alone: kept; v from the spline, close to the given one inside (the spline's slope
    # of a smooth path: O(h²) off).
    only_a = recede.Reference(first["theta"][sl], a=first["a"][sl], ts=TS).sample(planar)
    assert np.array_equal(only_a["a"][inner], first["a"][inner])
    np.testing.assert_allclose(only_a["v"][10:20], first["v"][10:20], rtol=1e-3)


def test_the_end_samples_are_not_held_at_rest(planar, first):
    # The path holds the last sample at rest *past* it; at the first and the last sample
    # themselves v is the given one (or the spline's slope), as at every other sample. A
    # reference that starts or ends moving must not tell the tracker it is at rest there:
    # a replaced reference's first node and a stream's last are such samples.
    sl = slice(0, 31)
    s = reference(first, sl).sample(planar)
    for node in [0, 30]:
        assert np.array_equal(s["v"][node], first["v"][node]), (
            node,
            s["v"][node],
            first["v"][node],
        )
        assert np.array_equal(s["a"][node], first["a"][node]), (
            node,
            s["a"][node],
            first["a"][node],
        )
    t = np.arange(21) * TS
    line = recede.Reference(np.outer(t, [0.7, -0.4]), ts=TS).sample(planar, nodes=23)
    for node in [0, 20]:
        np.testing.assert_allclose(
            line["v"][node], [0.7, -0.4], rtol=0, atol=64 * EPS / TS, err_msg=str(node)
        )
    assert np.all(line["v"][21:] == 0.0)  # past the last sample: at rest


def test_sine_reference_is_home_plus_a_sine(panda):
    ref = recede.Reference.sine(panda, duration=0.2)
    assert ref.kind == "sine" and ref.ts == 0.005 and ref.duration == 0.2
    s = ref.sample(panda)
    assert s["t"].shape == (41,) and s["theta"].shape == (41, 7)
    assert panda.default_amplitude == 0.3 and panda.default_frequency == 0.5
    # The Panda's ranges leave room for 0.3 rad on every joint around home.
    w = 2 * math.pi * 0.5
    t = s["t"][:, None]
    home = np.asarray(panda.home)
    np.testing.assert_allclose(s["theta"], home + 0.3 * np.sin(w * t), rtol=0, atol=8 * EPS * 3.2)
    np.testing.assert_allclose(
        s["v"], np.broadcast_to(0.3 * w * np.cos(w * t), (41, 7)), rtol=0, atol=8 * EPS
    )
    np.testing.assert_allclose(
        s["a"], np.broadcast_to(-0.3 * w * w * np.sin(w * t), (41, 7)), rtol=0, atol=8 * EPS * 3
    )


def test_sine_amplitude_is_clipped_to_the_range(planar):
    # 5 rad around home (0.3, 0.5) in ±π: each joint swings as far as its range allows,
    # 0.02 rad inside the nearer limit (recede track's margin), reached at t = 1 / (4 f).
    ref = recede.Reference.sine(planar, amplitude=5.0, frequency=0.5, duration=1.0)
    s = ref.sample(planar)
    lower, upper, home = (np.asarray(x) for x in (planar.lower, planar.upper, planar.home))
    room = np.minimum(upper - 0.02 - home, home - lower - 0.02)
    peak = s["theta"][round(0.5 / ref.ts)]
    np.testing.assert_allclose(peak, home + room, rtol=0, atol=16 * EPS)
    assert np.all(s["theta"] <= upper) and np.all(s["theta"] >= lower)


def test_minjerk_reference_visits_its_waypoints(panda):
    # home -> home + a -> home - a -> home, one move every 1 / (2 f) = 1 s, at rest at each.
    ref = recede.Reference.minjerk(panda)
    assert ref.kind == "minjerk" and ref.duration == 3.0
    s = ref.sample(panda)
    assert s["theta"].shape == (601, 7)
    home = np.asarray(panda.home)
    for node, waypoint in [(0, home), (200, home + 0.3), (400, home - 0.3), (600, home)]:
        np.testing.assert_allclose(
            s["theta"][node], waypoint, rtol=0, atol=16 * EPS, err_msg=str(node)
        )
        np.testing.assert_allclose(s["v"][node], 0.0, atol=1e-12, err_msg=str(node))
        np.testing.assert_allclose(s["a"][node], 0.0, atol=1e-10, err_msg=str(node))
    # In between it moves: half way through the first move, half way to home + a.
    np.testing.assert_allclose(s["theta"][100], home + 0.15, rtol=0, atol=16 * EPS)


def test_steps_k_stats_and_prediction(planar, planar_pin, first):
    trk = tracker(planar, reference(first))
    assert (trk.ts, trk.horizon, trk.k) == (TS, N, 0)
    assert not trk.stats
    plant = plant_at(planar_pin, first)
    for k in range(3):
        u = trk.step(plant.q, plant.v)
        assert trk.k == k + 1
        assert trk.stats["k"] == k
        plant.step(u)
    p = trk.prediction
    assert p["q"].shape == (N, 2) and p["v"].shape == (N, 2) and p["u"].shape == (N, 2)
    np.testing.assert_allclose(p["t"], (np.arange(N) + 3) * TS, rtol=1e-15)
    assert np.array_equal(p["u"][0], u)
    # 0.8 s at 10 ms.
    assert trk.steps == 80


@pytest.mark.parametrize("config", [{}, UNCONSTRAINED[1]], ids=ids([{}, UNCONSTRAINED[1]]))
def test_reset_repeats_the_first_run(config, planar, planar_pin, first, second):
    # After reset (even after a replaced reference) the tracker is back at step 0 on the
    # reference it was built with: the same states give the same moves, bit for bit (with
    # limits too: the QP's warm start is gone with the plan).
    trk = tracker(planar, reference(first), **config)
    built_steps = trk.steps
    plant = plant_at(planar_pin, first)
    states, moves = [], []
    for _ in range(30):
        states.append((plant.q.copy(), plant.v.copy()))
        u = np.array(trk.step(plant.q, plant.v))
        moves.append(u)
        plant.step(u)
    trk.set_reference(reference(second), from_step=35)
    assert trk.steps != built_steps
    trk.reset()
    assert trk.k == 0
    again = [np.array(trk.step(q, v)) for q, v in states]
    assert_same_moves(again, moves, "after reset")
    assert trk.steps == built_steps


def test_track_on_samples_of_the_sine_is_the_sine_run(planar):
    # The sine's own nodes (θ, v, a every 5 ms, past the run and its last horizon) as a
    # sampled reference: at every sample the path is that sample (the spline at a knot,
    # the given v and a), so recede.track makes the sine run's moves, bit for bit — from the
    # first step, where the sine already moves.
    sine = recede.track(planar, reference="sine", duration=0.5)
    nodes = recede.Reference.sine(planar, duration=1.0).sample(planar)
    samples = recede.Reference(nodes["theta"], v=nodes["v"], a=nodes["a"], ts=0.005)
    run = recede.track(planar, reference=samples, duration=0.5)
    assert np.array_equal(run["q_ref"], sine["q_ref"])
    assert np.array_equal(run["v"][0], sine["v"][0]), (run["v"][0], sine["v"][0])
    assert_same_moves(list(run["u"]), list(sine["u"]), "samples of the sine")


def test_configurations_and_joint_coordinates_give_the_same_tracker():
    # Kinova has continuous joints (nq = 9, nv = 6): a reference of (K, nq) configurations is
    # converted to joint coordinates with the robot's own dynamics (q ⊖ neutral), which
    # round-trips θ to within rounding.
    kinova = recede.Robot("kinova")
    assert (kinova.nq, kinova.nv) == (9, 6)
    nodes = recede.Reference.sine(kinova, duration=0.2).sample(kinova)
    by_q = recede.Tracker(kinova, recede.Reference(nodes["q"], ts=0.005), constraints="none")
    by_theta = recede.Tracker(
        kinova, recede.Reference(nodes["theta"], ts=0.005), constraints="none"
    )
    assert by_q.steps == by_theta.steps == 40
    for k in range(5):
        u_q = by_q.step(nodes["q"][k], nodes["v"][k])
        u_theta = by_theta.step(nodes["q"][k], nodes["v"][k])
        # θ → q → θ moves each coordinate by an ulp or so; the torques follow to ~1e-13 N·m.
        assert np.abs(u_q - u_theta).max() <= 1e-9 * np.abs(u_theta).max()
    sampled = recede.Reference(nodes["q"], ts=0.005).sample(kinova)
    assert np.abs(sampled["theta"] - nodes["theta"]).max() < 1e-14
