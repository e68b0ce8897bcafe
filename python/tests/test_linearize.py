"""`recede.linearize` and `recede.linearize_trajectory` against the CLI, Pinocchio and
SciPy.

recede's single-point linearization is Pinocchio's own output: `M` from `crba` (upper
triangle, mirrored), `C` from `computeCoriolisMatrix`, `g` from
`computeGeneralizedGravity`, `Ac`'s lower blocks and `Bc`'s `M⁻¹` (upper triangle,
mirrored) from `computeABADerivatives`, and `c = [v; q̈]` with its `q̈`. Called here with
the same inputs, the same library gives the same bits, so those are compared exactly.
"""

import numpy as np
import pinocchio as pin
import pytest
from conftest import assert_same, rk4_step
from scipy.linalg import expm

import recede

EPS = np.finfo(float).eps
TS = 0.005
KEYS = ["M", "C", "g", "Ac", "Bc", "c", "A", "B", "d"]
# A point away from home, moving, with torques (joint coordinates; the Panda's q = θ).
DQ = np.array([0.1, -0.2, 0.15, 0.3, -0.1, 0.2, -0.3])
V = np.array([0.4, -0.3, 0.5, -0.2, 0.6, -0.5, 0.3])
TAU = np.array([2.0, -10.0, 1.5, 5.0, -0.5, 1.0, 0.2])


def flag(name, x):
    return f"--{name}=" + ",".join(repr(float(v)) for v in x)


def symmetric_from_upper(m):
    m = np.triu(np.asarray(m))
    return m + np.triu(m, 1).T


@pytest.fixture(scope="module")
def point(panda):
    return np.asarray(panda.home) + DQ


def test_linearize_equals_cli_at_home(panda, cli_json):
    want = cli_json("linearize", "--robot", "panda", "--json")
    got = recede.linearize(panda)
    assert set(KEYS) <= set(got), sorted(got)
    assert want["joint_names"] == list(panda.joint_names)
    for key in KEYS:
        assert_same(got[key], want[key], key)


def test_linearize_equals_cli_at_a_point(panda, point, cli_json):
    want = cli_json(
        "linearize",
        "--robot",
        "panda",
        flag("q", point),
        flag("v", V),
        flag("tau", TAU),
        "--ts",
        "0.002",
        "--json",
    )
    got = recede.linearize(panda, q=point, v=V, tau=TAU, ts=0.002)
    for key in KEYS:
        assert_same(got[key], want[key], key)


def test_linearize_is_pinocchios(panda, panda_pin, point):
    model, _ = panda_pin
    data = model.createData()
    nv = model.nv
    got = recede.linearize(panda, q=point, v=V, tau=TAU)
    shapes = {
        "M": (nv, nv),
        "C": (nv, nv),
        "g": (nv,),
        "Ac": (2 * nv, 2 * nv),
        "Bc": (2 * nv, nv),
        "c": (2 * nv,),
        "A": (2 * nv, 2 * nv),
        "B": (2 * nv, nv),
        "d": (2 * nv,),
    }
    for key, shape in shapes.items():
        assert np.shape(got[key]) == shape, key

    assert np.array_equal(got["M"], symmetric_from_upper(pin.crba(model, data, point)))
    assert np.array_equal(got["C"], pin.computeCoriolisMatrix(model, data, point, V))
    assert np.array_equal(got["g"], pin.computeGeneralizedGravity(model, data, point))

    ddq_dq, ddq_dv, minv = (
        np.array(x) for x in pin.computeABADerivatives(model, data, point, V, TAU)
    )
    ddq = np.array(data.ddq)
    ac = np.zeros((2 * nv, 2 * nv))
    ac[:nv, nv:] = np.eye(nv)
    ac[nv:, :nv], ac[nv:, nv:] = ddq_dq, ddq_dv
    bc = np.zeros((2 * nv, nv))
    bc[nv:] = symmetric_from_upper(minv)
    assert np.array_equal(got["Ac"], ac)
    assert np.array_equal(got["Bc"], bc)
    assert np.array_equal(got["c"], np.concatenate([V, ddq]))

    # The dynamics they describe: M q̈ + C v + g = τ, and M⁻¹ is M's inverse, to rounding
    # (κ(M) u relative).
    m = got["M"]
    kappa = np.linalg.cond(m)
    np.testing.assert_allclose(
        m @ ddq + got["C"] @ V + got["g"], TAU, rtol=0, atol=8 * kappa * EPS * np.abs(TAU).max()
    )
    np.testing.assert_allclose(got["Bc"][nv:] @ m, np.eye(nv), rtol=0, atol=8 * kappa * EPS)
    # q̈ is Pinocchio's ABA.
    np.testing.assert_allclose(
        ddq, pin.aba(model, data, point, V, TAU), rtol=0, atol=8 * kappa * EPS * np.abs(ddq).max()
    )


def van_loan(ac, bc, c, ts):
    """A, B, d from SciPy's exponential of [[Ac, Bc, c], [0, 0, 0], [0, 0, 0]] ts."""
    nx, nu = bc.shape
    big = np.zeros((nx + nu + 1, nx + nu + 1))
    big[:nx, :nx], big[:nx, nx : nx + nu], big[:nx, -1] = ac, bc, c
    e = expm(big * ts)
    return e[:nx, :nx], e[:nx, nx : nx + nu], e[:nx, -1]


@pytest.mark.parametrize("ts", [0.001, 0.005, 0.02])
def test_zoh_is_the_exponential_of_the_augmented_matrix(panda, point, ts):
    got = recede.linearize(panda, q=point, v=V, tau=TAU, ts=ts)
    a, b, d = van_loan(got["Ac"], got["Bc"], got["c"], ts)
    # Both sides compute exp(X), X = [[Ac, Bc, c], 0] ts (a Taylor sum stopped below the
    # unit roundoff; Padé 13 with scaling and squaring). Each is within a few tens of
    # roundings of the block's own size, times ‖X‖ once X is large enough to be scaled and
    # squared (each squaring adds a rounding of relative size ‖X‖ u): 64 u max(1, ‖X‖₁) of
    # the block's largest entry. (Measured: at most 2 u.)
    norm = np.linalg.norm(np.hstack([got["Ac"], got["Bc"], got["c"][:, None]]) * ts, 1)
    for key, want in [("A", a), ("B", b), ("d", d)]:
        tol = 64 * EPS * max(1.0, norm) * np.abs(want).max()
        np.testing.assert_allclose(got[key], want, rtol=0, atol=tol, err_msg=key)
    # The structure of a mechanical model's ZOH: A's position block is I + O(ts²).
    nv = panda.nv
    assert np.abs(got["A"][:nv, :nv] - np.eye(nv)).max() < ts**2 * np.abs(got["Ac"][nv:, :nv]).max()


def test_linearize_trajectory(panda, panda_pin):
    model, _ = panda_pin
    data = model.createData()
    nv, nx = 7, 14
    reference = recede.Reference.sine(panda, duration=0.1)
    out = recede.linearize_trajectory(panda, reference)
    k = 20
    shapes = {
        "A": (k, nx, nx),
        "B": (k, nx, nv),
        "d": (k, nx),
        "tau_star": (k, nv),
        "t": (k,),
        "q": (k, model.nq),
        "v": (k, nv),
        "a": (k, nv),
    }
    for key, shape in shapes.items():
        assert np.shape(out[key]) == shape, (key, np.shape(out[key]))

    # The nodes are the reference's.
    nodes = reference.sample(panda)
    for key in ["t", "q", "v", "a"]:
        assert np.array_equal(out[key], nodes[key][:k]), key

    # τ* = RNEA(q*, v*, a*): Pinocchio's, called by recede with the same inputs.
    for j in range(k):
        tau = pin.rnea(model, data, out["q"][j], out["v"][j], out["a"][j])
        assert np.array_equal(out["tau_star"][j], tau), j

    # Stage k's A and B against the single-point linearization at its node with τ*. The
    # tracker takes the Jacobians from the inverse-dynamics derivatives and M⁻¹ by Cholesky
    # (recede's README: equal to the ABA derivatives to 8 κ(M) u, relative); through the
    # ZOH an error δAc moves A by about ts δAc (B by ts² δAc M⁻¹/2 and ts δM⁻¹). So
    # 8 κ(M) u ‖Ac‖ ts for A and 8 κ(M) u ‖B‖ for B, twice over for the exponential's own
    # rounding.
    for j in range(k):
        point = recede.linearize(panda, q=out["q"][j], v=out["v"][j], tau=out["tau_star"][j])
        kappa = np.linalg.cond(point["M"])
        tol_a = 2 * 8 * kappa * EPS * np.abs(point["Ac"]).max() * TS + 64 * EPS
        tol_b = 2 * 8 * kappa * EPS * np.abs(point["B"]).max()
        np.testing.assert_allclose(out["A"][j], point["A"], rtol=0, atol=tol_a, err_msg=f"A_{j}")
        np.testing.assert_allclose(out["B"][j], point["B"], rtol=0, atol=tol_b, err_msg=f"B_{j}")
    # The discrete defect: where the full dynamics take node k in one period under τ*
    # (RK4, 4 substeps, as the tracker's plant and recede_robot::simulate::rk4_step), less
    # node k + 1. The same Pinocchio calls in the same order: the same bits.
    for j in range(k):
        q1, v1 = rk4_step(model, data, out["q"][j], out["v"][j], out["tau_star"][j], TS, 4)
        want = np.concatenate([q1 - nodes["q"][j + 1], v1 - nodes["v"][j + 1]])
        assert np.array_equal(out["d"][j], want), (j, out["d"][j] - want)


def test_linearize_trajectory_at_another_period(panda):
    reference = recede.Reference.sine(panda, duration=0.1)
    out = recede.linearize_trajectory(panda, reference, ts=0.01)
    assert np.shape(out["A"]) == (10, 14, 14)
    np.testing.assert_allclose(out["t"], np.arange(10) * 0.01, rtol=0, atol=1e-15)


@pytest.mark.parametrize("kind", ["sine", "minjerk"])
def test_linearize_trajectory_equals_the_cli_archive(panda, cli, tmp_path, kind):
    # `recede linearize --reference … --out F.npz` and the Python call run the same code on
    # the same reference: every array bit for bit.
    out = tmp_path / "stages.npz"
    cli("linearize", "--robot", "panda", "--reference", kind, "--duration", "0.1", "--out", out)
    make = recede.Reference.sine if kind == "sine" else recede.Reference.minjerk
    got = recede.linearize_trajectory(panda, make(panda, duration=0.1))
    with np.load(out) as archive:
        assert sorted(archive.files) == sorted(got)
        for name in archive.files:
            assert archive[name].shape == got[name].shape, name
            assert np.array_equal(archive[name], got[name]), name
