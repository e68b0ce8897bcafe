"""The estimator of `recede.Tracker` and `recede.track`: the Kalman filter against one written
here from the equations of `crates/track/src/estimator.rs`, offset-free tracking under a
bias, and the estimator's keywords."""

import numpy as np
import pytest

import recede
from conftest import raises_error

TS = 0.005
EPS = np.finfo(float).eps

# The prior of EstimatorConfig::new: σ_q0 (rad), σ_v0 (rad/s), σ_d0 (rad/s², shaped by M₀).
PRIOR = (0.1, 1.0, 10.0)
# The defaults of recede_track::estimator: σ_q, σ_v, σ_a, σ_d (rad/s²/√s, shaped by B_v⁻¹).
DEFAULTS = dict(position=1e-5, velocity=1e-3, acceleration=3.0, disturbance_rate=30.0)


class ReferenceFilter:
    """The module docs' filter on z = [δx; d̂] (or z = δx without the disturbance state),
    written with full matrices: F = [[A, B], [0, I]], G = [B; 0], C = [I 0]."""

    def __init__(self, nv, ts, measure, offset_free, inertia, noise=DEFAULTS, inverse=True):
        # inverse: K = P⁻ Cᵀ S⁻¹ with S⁻¹ from the Cholesky factor, as written; else K by an
        # LU solve with S (the same filter, rounded otherwise).
        self.nv, self.offset_free, self.inverse = nv, offset_free, inverse
        self.nd = nv if offset_free else 0
        self.ny = nv if measure == "position" else 2 * nv
        n = 2 * nv + self.nd
        sq0, sv0, sd0 = PRIOR
        self.prior = np.diag([sq0**2] * nv + [sv0**2] * nv + [0.0] * self.nd)
        mm = inertia @ inertia
        if self.nd:
            self.prior[2 * nv :, 2 * nv :] = sd0**2 * mm
        # W: per joint σ_a² [[Ts⁴/4, Ts³/2], [Ts³/2, Ts²]] on (q_i, v_i); on d, per time
        # update, σ_d² Ts³ B_v⁻¹ B_v⁻ᵀ from the velocity rows B_v of the stage's B.
        sa2 = noise["acceleration"] ** 2
        self.W = np.zeros((n, n))
        for i in range(nv):
            self.W[i, i] = sa2 * ts**4 / 4
            self.W[i, nv + i] = self.W[nv + i, i] = sa2 * ts**3 / 2
            self.W[nv + i, nv + i] = sa2 * ts**2
        self.ts, self.rate = ts, noise["disturbance_rate"]
        self.V = np.diag(
            [noise["position"] ** 2] * nv + [noise["velocity"] ** 2] * (self.ny - nv)
        )
        self.C = np.zeros((self.ny, n))
        self.C[:, : self.ny] = np.eye(self.ny)
        self.z = np.zeros(n)
        self.P = self.prior.copy()
        self.largest_cond_s = 0.0

    def update(self, y):
        C, P = self.C, self.P
        S = C @ P @ C.T + self.V
        self.largest_cond_s = max(self.largest_cond_s, np.linalg.cond(S))
        if self.inverse:
            L_inv = np.linalg.inv(np.linalg.cholesky(S))
            K = (C @ P).T @ (L_inv.T @ L_inv)
        else:
            K = np.linalg.solve(S, C @ P).T  # P Cᵀ S⁻¹ (S and P symmetric)
        self.z = self.z + K @ (y - C @ self.z)
        P = P - K @ (C @ P)
        self.P = (P + P.T) / 2

    def predict(self, A, B, d, du):
        nv, n = self.nv, len(self.z)
        F = np.zeros((n, n))
        F[: 2 * nv, : 2 * nv] = A
        G = np.zeros((n, nv))
        G[: 2 * nv] = B
        if self.nd:
            F[: 2 * nv, 2 * nv :] = B
            F[2 * nv :, 2 * nv :] = np.eye(nv)
            bv_inv = np.linalg.inv(B[nv:, :])
            self.W[2 * nv :, 2 * nv :] = self.rate**2 * self.ts**3 * bv_inv @ bv_inv.T
        self.z = F @ self.z + G @ du + np.concatenate([d, np.zeros(self.nd)])
        P = F @ self.P @ F.T + self.W
        self.P = (P + P.T) / 2


def measurements(nodes, k, nv):
    """The measured position and velocity at step k: the nominal's plus a deterministic
    perturbation (a few mrad, a few 10 mrad/s), different on every joint."""
    j = np.arange(nv)
    q = nodes["q"][k] + 2e-3 * np.sin(0.37 * k + 1.3 * j) + 1e-3 * (j % 3 - 1)
    v = nodes["v"][k] + 3e-2 * np.cos(0.23 * k + 0.7 * j)
    return q, v


def run_filters(panda, measure, offset_free, noise=DEFAULTS):
    """Tracker.estimate against the reference filter, and the reference against its LU twin,
    over a Panda run: per quantity (deviations from the nominal) the largest difference of
    each, and the largest deviation."""
    nv = panda.nv
    reference = recede.Reference.sine(panda, duration=0.25, ts=TS)
    stages = recede.linearize_trajectory(panda, reference)
    tracker = recede.Tracker(
        panda,
        reference,
        ts=TS,
        constraints="none",
        first_stage="nominal",
        offset_free=offset_free,
        # The filter of the module docs alone: the armature estimate feeds it u − Ĵ a_plan
        # and shapes its disturbance noise by M + Ĵ (tested on its own below).
        estimate_armature=False,
        measure=measure,
        kf_position_noise=noise["position"],
        kf_velocity_noise=noise["velocity"],
    )
    assert tracker.estimate is None
    # M₀ = M(q*_0), the inertia that shapes the disturbance's prior.
    inertia = recede.linearize(panda, stages["q"][0])["M"]
    kf = ReferenceFilter(nv, TS, measure, offset_free, inertia, noise)
    twin = ReferenceFilter(nv, TS, measure, offset_free, inertia, noise, inverse=False)
    keys = ("q", "v", "disturbance")
    error, spread, scale = (dict.fromkeys(keys, 0.0) for _ in range(3))
    for k in range(tracker.steps):
        q, v = measurements(stages, k, nv)
        u = tracker.step(q) if measure == "position" else tracker.step(q, v)
        dq, dv = q - stages["q"][k], v - stages["v"][k]
        y = dq if measure == "position" else np.concatenate([dq, dv])
        got = tracker.estimate
        assert got["k"] == k
        got = {
            "q": got["q"] - stages["q"][k],
            "v": got["v"] - stages["v"][k],
            "disturbance": got["disturbance"],
        }
        pair = []
        for f in (kf, twin):
            f.update(y)
            d = f.z[2 * nv :] if offset_free else np.zeros(nv)
            pair.append({"q": f.z[:nv], "v": f.z[nv : 2 * nv], "disturbance": d})
            f.predict(stages["A"][k], stages["B"][k], stages["d"][k], u - stages["tau_star"][k])
        want, other = pair
        for key in keys:
            error[key] = max(error[key], np.abs(got[key] - want[key]).max())
            spread[key] = max(spread[key], np.abs(other[key] - want[key]).max())
            scale[key] = max(scale[key], np.abs(want[key]).max())
    return error, spread, scale, kf.largest_cond_s


# Measuring the state with σ_q = σ_v = 1e-3: S as well conditioned as with positions alone.
EVEN = dict(DEFAULTS, position=1e-3, velocity=1e-3)


@pytest.mark.parametrize(
    "measure, offset_free, noise",
    [
        ("position", True, DEFAULTS),
        ("state", True, DEFAULTS),
        ("state", True, EVEN),
        ("position", False, DEFAULTS),
    ],
)
def test_tracker_estimate_is_the_kalman_filter_of_the_module_docs(
    panda, measure, offset_free, noise
):
    # Run on the stages of linearize_trajectory (bit for bit the tracker's with the nominal
    # first stage and no limits), with the measurements given to the tracker and the torques
    # it returned. Compared as deviations from the nominal: their own size sets the rounding.
    error, spread, scale, cond_s = run_filters(panda, measure, offset_free, noise)
    print(f"\n{measure}, offset_free={offset_free}, {noise}: max cond(S) {cond_s:.2e}")
    for key in error:
        print(
            f"  {key}: |tracker − reference| ≤ {error[key]:.2e}, reference vs its LU twin "
            f"{spread[key]:.2e}, largest {scale[key]:.2e}"
        )
        if not offset_free and key == "disturbance":
            assert error[key] == 0.0
            continue
        # The two implementations round differently (block products, a mirrored triangle,
        # S⁻¹ from its Cholesky factor): the gain carries an error of about cond(S) ε, times
        # an innovation as large as the estimate. With positions measured cond(S) stays
        # ≤ 1e5 and 1e-9 of the largest deviation holds that with margin (the Rust filter's
        # own test: ≤ 1e-9 relative). Measuring the state too, σ_q = 1e-5 beside σ_v = 1e-3
        # makes cond(S) ~ 2e11: the filter itself is that sensitive, as the reference
        # against its LU-solve twin shows, and the tracker must agree within 10 times that.
        tol = 1e-9 * scale[key] + 10 * spread[key]
        assert error[key] <= tol, (key, error[key], tol)


def test_the_estimate_is_none_without_estimator_and_after_reset(panda):
    reference = recede.Reference.sine(panda, duration=0.05, ts=TS)
    plain = recede.Tracker(panda, reference, constraints="none")
    nodes = reference.sample(panda)
    plain.step(nodes["q"][0], nodes["v"][0])
    assert plain.estimate is None
    # Without offset_free, measuring the state is the tracker without estimator.
    state = recede.Tracker(panda, reference, constraints="none", measure="state")
    state.step(nodes["q"][0], nodes["v"][0])
    assert state.estimate is None
    filtered = recede.Tracker(panda, reference, constraints="none", offset_free=True)
    filtered.step(nodes["q"][0])
    e = filtered.estimate
    assert set(e) == {"k", "q", "v", "disturbance", "armature"}
    assert [np.shape(e[key]) for key in ("q", "v", "disturbance", "armature")] == [
        (panda.nq,),
        (7,),
        (7,),
        (7,),
    ]
    filtered.reset()
    assert filtered.estimate is None


def test_step_without_v_is_refused_when_the_state_is_measured(panda):
    reference = recede.Reference.sine(panda, duration=0.05, ts=TS)
    q0 = reference.sample(panda)["q"][0]
    for kwargs in [{}, {"offset_free": True, "measure": "state"}]:
        tracker = recede.Tracker(panda, reference, constraints="none", **kwargs)
        raises_error(lambda: tracker.step(q0), "without v", "measure")
        assert tracker.k == 0
    # Measuring positions: v is not needed, and not used.
    tracker = recede.Tracker(panda, reference, constraints="none", measure="position")
    other = recede.Tracker(panda, reference, constraints="none", measure="position")
    assert np.array_equal(tracker.step(q0), other.step(q0, np.full(7, 0.3)))


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"kf_position_noise": -1e-5}, "kf_position_noise"),
        ({"kf_velocity_noise": 0.0}, "kf_velocity_noise"),
        ({"kf_acceleration_noise": float("nan")}, "kf_acceleration_noise"),
        ({"kf_disturbance_rate": -3.0}, "kf_disturbance_rate"),
        ({"measure": "velocity"}, "measure"),
    ],
)
def test_bad_estimator_keywords_are_refused_by_name(panda, planar, kwargs, needle):
    reference = recede.Reference.sine(panda, duration=0.05, ts=TS)
    raises_error(lambda: recede.Tracker(panda, reference, offset_free=True, **kwargs), needle)
    raises_error(lambda: recede.track(planar, duration=0.05, offset_free=True, **kwargs), needle)


def test_offset_free_tracking_removes_the_steady_error_of_a_bias(planar):
    run = dict(duration=3.0, amplitude=0.0, bias=2.0, constraints="none", settle_time=2.0)
    plain = recede.track(planar, **run)
    offset_free = recede.track(planar, offset_free=True, **run)
    assert plain["summary"]["estimator"] is None
    assert "d_est" not in plain
    e = offset_free["summary"]["estimator"]
    steady, removed = plain["summary"]["max_tracking_error_rad"], offset_free["summary"]["max_tracking_error_rad"]
    print(f"steady error: plain {steady:.3e} rad, offset-free {removed:.3e} rad")
    assert steady > 1e-4
    assert removed < steady / 100
    # The bias is a torque on every joint: d̂ → 2 N·m (the model sees the plant's own dynamics).
    np.testing.assert_allclose(e["final_disturbance_estimate_nm"], [2.0, 2.0], atol=1e-3)
    assert e["max_disturbance_error_nm"] < 1e-3
    # The log's estimate arrays, as track.csv has them.
    k = len(offset_free["t"])
    for key in ("q_est", "v_est", "d_est", "d_true"):
        assert np.shape(offset_free[key]) == (k, 2), key
    np.testing.assert_array_equal(offset_free["d_est"][-1], e["final_disturbance_estimate_nm"])
    settled = offset_free["t"] >= 2.0
    assert np.abs(offset_free["q_est"] - offset_free["q"])[settled].max() == pytest.approx(
        e["max_position_error_rad"], rel=0, abs=0
    )


def test_measure_position_without_offset_free_filters_without_disturbance(planar):
    out = recede.track(planar, duration=0.5, measure="position", constraints="none")
    assert out["summary"]["estimator"] is not None
    assert "q_est" in out and "v_est" in out and "d_est" not in out
    assert out["summary"]["settings"]["estimator"]["offset_free"] is False


def known_against_unknown(planar, effect, known, unknown):
    """Max errors of 1.5 s runs of the planar arm with `known` in the controller's model (the
    plant has it too), with `unknown` in the plant alone, and exact: the known effect must
    track within 3 times the exact model, the unknown one 10 times worse. The known run's
    summary."""
    run = dict(duration=1.5, constraints="none")
    summary = recede.track(planar, **known, **run)["summary"]
    with_known = summary["max_tracking_error_rad"]
    without = recede.track(planar, **unknown, **run)["summary"]["max_tracking_error_rad"]
    exact = recede.track(planar, **run)["summary"]["max_tracking_error_rad"]
    print(f"max error: exact {exact:.2e}, {effect} known {with_known:.2e}, unknown {without:.2e}")
    assert with_known < 3 * exact
    assert without > 10 * with_known
    return summary


def test_offset_free_estimates_a_rotor_inertia_the_model_lacks(planar):
    # The elbow's own inertia is 0.33 kg·m², the plant's armature 3 on top. Measured over
    # 2 s: 1.2e-5 rad with the estimate (Ĵ = 0.012, 2.243: the ridge holds it toward 0,
    # 3/(1+ρ) = 2.5 for uncorrelated accelerations), 0.15 rad without.
    run = dict(duration=2.0, offset_free=True, armature=[0.0, 3.0])
    out = recede.track(planar, **run)
    summary = out["summary"]
    assert summary["max_tracking_error_rad"] < 5e-5
    assert summary["settings"]["estimator"]["armature"] is True
    final = summary["estimator"]["final_armature_estimate_kg_m2"]
    np.testing.assert_array_equal(out["armature_est"][-1], final)
    assert out["armature_est"].shape == (len(out["t"]), 2)
    assert final[1] == pytest.approx(3.0 / 1.2, rel=0.15)
    assert 0.0 <= final[0] < 0.1
    fixed = recede.track(planar, estimate_armature=False, **run)
    assert "armature_est" not in fixed
    assert fixed["summary"]["estimator"]["final_armature_estimate_kg_m2"] == []
    assert fixed["summary"]["max_tracking_error_rad"] > 1e-2
    # The Tracker reports Ĵ in its estimate: zeros when it does not estimate it.
    reference = recede.Reference.sine(planar, duration=0.2, ts=TS)
    q0 = reference.sample(planar, ts=TS)["q"][0]
    for estimate in (True, False):
        tracker = recede.Tracker(planar, reference, offset_free=True, estimate_armature=estimate)
        tracker.step(q0)
        armature = tracker.estimate["armature"]
        assert armature.shape == (2,)
        assert (armature >= 0).all()
        if not estimate:
            np.testing.assert_array_equal(armature, np.zeros(2))


def test_a_rotor_inertia_in_the_model_is_the_plant_s_too(planar):
    # model_armature: the controller's model knows the rotor inertia, and the plant has it;
    # armature: the plant has it and the model does not.
    known = known_against_unknown(
        planar, "armature", {"model_armature": 0.2}, {"armature": 0.2}
    )
    assert known["settings"]["model_armature"] == 0.2
    raises_error(lambda: recede.track(planar, duration=0.05, model_armature=-1.0), "model_armature")


def test_joint_friction_in_the_model_is_compensated_and_the_plant_s_too(planar):
    # model_damping, model_friction: the controller's model knows the joint friction (the
    # tracker compensates it), and the plant has it; damping, friction: the plant alone.
    known = known_against_unknown(
        planar,
        "friction",
        {"model_damping": 2.0, "model_friction": 1.5},
        {"damping": 2.0, "friction": 1.5},
    )
    assert known["settings"]["model_damping"] == 2.0
    assert known["settings"]["model_friction"] == 1.5
    raises_error(lambda: recede.track(planar, duration=0.05, model_damping=-1.0), "model")
    reference = recede.Reference.sine(planar, duration=0.1, ts=TS)
    for bad in (dict(model_damping=-1.0), dict(model_friction=float("nan"))):
        raises_error(lambda: recede.Tracker(planar, reference, **bad), next(iter(bad)))


def test_plant_and_model_effects_take_one_value_per_joint(planar):
    # One value for every joint or one per joint: a list of equal values is the same run,
    # bit for bit, as the single value.
    run = dict(duration=0.3, constraints="none")
    one = recede.track(planar, damping=0.5, model_armature=0.1, bias=0.2, **run)
    each = recede.track(
        planar, damping=[0.5, 0.5], model_armature=(0.1, 0.1), bias=np.array([0.2, 0.2]), **run
    )
    np.testing.assert_array_equal(one["q"], each["q"])
    # Per joint: the shoulder's friction known to the model, the elbow frictionless.
    known = known_against_unknown(
        planar,
        "shoulder friction",
        {"model_damping": [2.0, 0.0], "model_friction": [1.5, 0.0]},
        {"damping": [2.0, 0.0], "friction": [1.5, 0.0]},
    )
    assert known["settings"]["model_damping"] == [2.0, 0.0]
    assert known["settings"]["damping"] == 0.0
    reference = recede.Reference.sine(planar, duration=0.1, ts=TS)
    for bad in (dict(model_damping=[1.0, 2.0, 3.0]), dict(model_armature=[0.1])):
        raises_error(lambda: recede.Tracker(planar, reference, **bad), "2 joints")
    raises_error(lambda: recede.Tracker(planar, reference, model_friction=[0.1, -1.0]), "model_friction")
    raises_error(lambda: recede.Tracker(planar, reference, model_damping="lots"), "model_damping")
    raises_error(lambda: recede.track(planar, duration=0.05, friction=[0.1, 0.2, 0.3]), "2 joints")
    raises_error(lambda: recede.track(planar, duration=0.05, bias=[0.1, float("inf")]), "bias")


def test_urdf_takes_each_joints_dynamics_from_the_urdf(panda, planar):
    # The Panda's URDF gives every arm joint <dynamics damping="0.003" friction="0.0">; the
    # planar arm's gives none (zeros).
    run = recede.track(panda, duration=0.05, model_damping="urdf", friction="urdf")
    assert run["summary"]["settings"]["model_damping"] == 0.003
    assert run["summary"]["settings"]["friction"] == 0.0
    assert recede.track(planar, duration=0.05, damping="urdf")["summary"]["settings"]["damping"] == 0.0
    reference = recede.Reference.sine(panda, duration=0.1)
    recede.Tracker(panda, reference, model_damping="urdf", model_friction="urdf")
    raises_error(lambda: recede.Tracker(panda, reference, model_damping="URDF"), '"urdf"')
    raises_error(lambda: recede.track(planar, duration=0.05, armature="urdf"), "armature")


def test_a_trackers_model_armature_enters_its_nominal_torque(planar):
    # Fed the reference's own states, each tracker applies its τ*_k plus a small feedback to
    # the discretization's defect; with the rotor inertia in the model τ*_k grows by I_m a*_k:
    # 0.59 N·m at the sine's turning point (k = 100, a* ≈ 3 rad/s²), to 2.8e-4 N·m (the two
    # feedbacks differ by that).
    reference = recede.Reference.sine(planar, duration=0.6, ts=TS)
    nodes = reference.sample(planar, ts=TS)
    run = dict(ts=TS, constraints="none")
    plain = recede.Tracker(planar, reference, **run)
    heavy = recede.Tracker(planar, reference, model_armature=0.2, **run)
    for k in range(101):
        q, v = nodes["q"][k], nodes["v"][k]
        difference = heavy.step(q, v) - plain.step(q, v)
    a = nodes["a"][100]
    assert np.abs(a).min() > 2.0
    np.testing.assert_allclose(difference, 0.2 * a, rtol=0, atol=1e-3)
    raises_error(lambda: recede.Tracker(planar, reference, model_armature=-0.1), "model_armature")
