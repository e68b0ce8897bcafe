"""Shared fixtures of the recede test suite: the robots, the CLI, Pinocchio models.

The CLI binary is found through `RECEDE_BIN` (the Makefile sets it to `target/debug/recede`);
without it the tests that compare against the CLI error out, they are not skipped.
"""

import csv
import json
import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import recede

REPO = Path(__file__).resolve().parents[2]

# Registry entries the tests build Pinocchio models of (robots/registry.toml).
PANDA_URDF = "panda_description/urdf/panda.urdf"
PANDA_LOCK = {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}
PANDA_HOME = [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]


@pytest.fixture(scope="session")
def recede_bin():
    """Path of the `recede` binary, from `RECEDE_BIN` (relative paths: to the cwd, else to
    the repository)."""
    value = os.environ.get("RECEDE_BIN")
    if not value:
        raise RuntimeError(
            "RECEDE_BIN is not set: point it at the recede binary (e.g. "
            "RECEDE_BIN=target/debug/recede, as `make` does) to compare with the CLI"
        )
    path = Path(value)
    if not path.is_absolute() and not path.exists():
        path = REPO / path
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise RuntimeError(f"RECEDE_BIN={value!r} is not an executable file (looked at {path})")
    return path


@pytest.fixture(scope="session")
def cli(recede_bin):
    """`cli(*args)`: runs `recede ARGS`, returns its stdout; a non-zero exit fails the test
    with the command's stderr."""

    def run(*args):
        cmd = [str(recede_bin), *map(str, args)]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            pytest.fail(f"{' '.join(cmd)} exited with {done.returncode}:\n{done.stderr}")
        return done.stdout

    return run


@pytest.fixture(scope="session")
def cli_json(cli):
    """`cli_json(*args)`: `recede ARGS` parsed as JSON."""
    return lambda *args: json.loads(cli(*args))


@pytest.fixture(scope="session")
def cli_track(cli, tmp_path_factory):
    """`cli_track(*args)`: `recede track ARGS --out DIR`; returns (track.csv as a dict of
    column name -> list of strings, summary.json). Runs once per set of arguments."""
    done = {}

    def run(*args):
        key = tuple(map(str, args))
        if key not in done:
            done[key] = run_once(*args)
        return done[key]

    def run_once(*args):
        out = tmp_path_factory.mktemp("track") / "run"
        cli("track", *args, "--out", out)
        with open(out / "track.csv", newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
        header, body = rows[0], rows[1:]
        assert len(set(header)) == len(header), f"duplicate columns in {header}"
        columns = {name: [row[i] for row in body] for i, name in enumerate(header)}
        with open(out / "summary.json", encoding="utf-8") as handle:
            summary = json.load(handle)
        return columns, summary

    return run


@pytest.fixture(scope="session")
def panda():
    return recede.Robot("panda")


@pytest.fixture(scope="session")
def planar():
    return recede.Robot("planar_2link")


def example_robot_data_urdf(subpath):
    """Absolute path of a URDF of the installed example-robot-data."""
    import example_robot_data

    path = Path(example_robot_data.getModelPath(subpath)) / subpath
    assert path.is_file(), path
    return path


@pytest.fixture(scope="session")
def panda_urdf():
    return example_robot_data_urdf(PANDA_URDF)


def reduced_model(urdf, lock):
    """The Pinocchio model recede builds: the URDF's model with the `lock` joints
    (name -> position) fixed by `buildReducedModel` at those positions, the others at
    neutral."""
    import pinocchio as pin

    full = pin.buildModelFromUrdf(str(urdf))
    q_ref = pin.neutral(full)
    ids = []
    for name, value in lock.items():
        jid = full.getJointId(name)
        assert jid < full.njoints, f"{name} is not a joint of {urdf}"
        assert full.joints[jid].nq == 1, name
        q_ref[full.joints[jid].idx_q] = value
        ids.append(jid)
    return pin.buildReducedModel(full, ids, q_ref) if ids else full


@pytest.fixture(scope="session")
def panda_pin(panda_urdf):
    """(model, data) of the Panda as recede builds it: fingers locked at 0."""
    model = reduced_model(panda_urdf, PANDA_LOCK)
    return model, model.createData()


def csv_floats(column):
    return np.array([float(x) for x in column])


def csv_resolution(text):
    """What track.csv can resolve around a value it printed. `{x:.12e}` (the states and
    torques: 13 significant digits): half a unit of the last printed digit, plus one ulp for
    parsing the decimal back to a double. Without an exponent (`t`, Rust's `{}`: the shortest
    decimal that reads back to the same double): nothing, the value is exact."""
    x = float(text)
    if "e" not in text.lower():
        return 0.0
    mantissa, _, exponent = text.lower().partition("e")
    digits = len(mantissa.split(".")[1]) if "." in mantissa else 0
    return 0.5 * 10.0 ** (int(exponent or 0) - digits) + math.ulp(x)


def assert_matches_csv(values, column, what):
    """`values` (K,) equal the printed `column` to the CSV's rounding, entry by entry."""
    values = np.asarray(values, dtype=float)
    assert values.shape == (len(column),), (what, values.shape, len(column))
    for k, (x, text) in enumerate(zip(values, column)):
        err = abs(x - float(text))
        assert err <= csv_resolution(text), (
            f"{what} at step {k}: Python {x!r}, track.csv {text} (off by {err:.3g}, "
            f"the CSV resolves {csv_resolution(text):.3g})"
        )


def assert_same(got, want, path="result"):
    """`got` equals the parsed JSON `want` exactly: same keys, same lengths, same types
    (bool, int, float, str, None), floats bit for bit. NumPy arrays and scalars count as the
    lists and numbers they hold."""
    if isinstance(got, np.ndarray):
        got = got.tolist()
    elif isinstance(got, np.generic):
        got = got.item()
    if isinstance(want, dict):
        assert isinstance(got, dict), f"{path}: {type(got).__name__}, want a dict"
        assert sorted(got) == sorted(want), f"{path}: keys {sorted(got)} != {sorted(want)}"
        for key in want:
            assert_same(got[key], want[key], f"{path}[{key!r}]")
    elif isinstance(want, list):
        assert isinstance(got, (list, tuple)), f"{path}: {type(got).__name__}, want a list"
        assert len(got) == len(want), f"{path}: length {len(got)} != {len(want)}"
        for i, (g, w) in enumerate(zip(got, want)):
            assert_same(g, w, f"{path}[{i}]")
    elif isinstance(want, bool):
        assert isinstance(got, bool) and got == want, f"{path}: {got!r} != {want!r}"
    elif isinstance(want, int):
        assert isinstance(got, int) and not isinstance(got, bool), f"{path}: {got!r} not an int"
        assert got == want, f"{path}: {got!r} != {want!r}"
    elif isinstance(want, float):
        assert isinstance(got, float), f"{path}: {got!r} ({type(got).__name__}) not a float"
        assert got == want or (
            math.isnan(got) and math.isnan(want)
        ), f"{path}: {got!r} != {want!r} (off by {got - want:.3g})"
    else:
        assert got == want, f"{path}: {got!r} != {want!r}"


def raises_error(fn, *needles):
    """Calls `fn()`, which must raise `recede.Error` (a ValueError) whose message holds
    every one of `needles` (case-insensitive; a tuple of alternatives holds one of them).
    Returns the message."""
    with pytest.raises(recede.Error) as info:
        fn()
    assert isinstance(info.value, ValueError)
    message = str(info.value)
    assert message.strip(), "empty message"
    low = message.lower()
    for needle in needles:
        options = needle if isinstance(needle, tuple) else (needle,)
        assert any(o.lower() in low for o in options), f"{options} not in: {message}"
    return message


def rk4_step(model, data, q, v, tau, ts, substeps):
    """One period of `q̈ = ABA(q, v, τ)` with τ held: classic RK4 in `substeps` steps of
    `ts / substeps`, written as recede_robot::simulate::rk4_step (the same operations in the
    same order, `q` advanced by `pin.integrate`)."""
    import pinocchio as pin

    h = ts / substeps
    q = q.copy()
    v = v.copy()

    def aba(q, v):
        return np.array(pin.aba(model, data, q, v, tau), dtype=float)

    for _ in range(substeps):
        a1 = aba(q, v)
        v1 = v.copy()

        q2 = pin.integrate(model, q, v1 * (0.5 * h))
        v2 = v + a1 * (0.5 * h)
        a2 = aba(q2, v2)

        q3 = pin.integrate(model, q, v2 * (0.5 * h))
        v3 = v + a2 * (0.5 * h)
        a3 = aba(q3, v3)

        q4 = pin.integrate(model, q, v3 * h)
        v4 = v + a3 * h
        a4 = aba(q4, v4)

        dq = (v1 + v2 * 2.0 + v3 * 2.0 + v4) * (h / 6.0)
        dv = (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0)
        q = pin.integrate(model, q, dq)
        v = v + dv
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(v))
    return q, v


class Plant:
    """A robot of Pinocchio `model` at `(q, v)`, advanced one period per `step(u)`."""

    def __init__(self, model, q, v, ts, substeps=4):
        self.model, self.data = model, model.createData()
        self.q = np.array(q, dtype=float)
        self.v = np.array(v, dtype=float)
        self.ts, self.substeps = ts, substeps

    def step(self, u):
        self.q, self.v = rk4_step(
            self.model,
            self.data,
            self.q,
            self.v,
            np.asarray(u, dtype=float),
            self.ts,
            self.substeps,
        )


@pytest.fixture(scope="session")
def planar_pin():
    """Pinocchio model of the registry's planar 2-link arm (recede runs it in closed form,
    which matches Pinocchio to rounding): the plant of the tests that need a closed loop."""
    import pinocchio as pin

    return pin.buildModelFromUrdf(str(REPO / "robots" / "planar_2link.urdf"))
