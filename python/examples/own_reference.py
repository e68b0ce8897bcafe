"""A reference computed in NumPy, tracked by `recede.Tracker`, replaced halfway through.

Shows the reference API from Python: the first reference is a sum of three sines per joint
around `robot.home` (amplitudes scaled to stay inside the position and velocity limits), given
as samples `recede.Reference(q, v, a, ts=...)`; halfway through the run
`tracker.set_reference(...)` replaces it from the next step on by a second NumPy reference, a
quintic (minimum-jerk) move from where the first one is at that moment (same position,
velocity and acceleration) to a new posture, held there to the end. The plant is written
here: Pinocchio's ABA from the robot's URDF (locked joints removed), integrated by RK4 with 4
substeps per control period, the torque held over the period.

Run (from the repository root, in the venv with the `recede` wheel installed):

    python python/examples/own_reference.py                        # Panda, 4 s
    python python/examples/own_reference.py --robot planar_2link --duration 6

Prints the max tracking error before the switch (t >= 1 s), in the first 0.2 s after it
(the switch was not in the horizon before it happened) and after that, and how many stages
`set_reference` prepared again. Exit code 0 when the errors are within 1e-4 rad (1e-3 rad
right after the switch) and every step was solved, 1 otherwise, 2 when a dependency is
missing.
"""

from __future__ import annotations

import argparse
import collections
import sys

import numpy as np

try:
    import pinocchio as pin
except ImportError:
    print("the plant needs Pinocchio: pip install -r python/requirements.txt", file=sys.stderr)
    sys.exit(2)
try:
    import recede
except ImportError:
    print("recede is not installed: pip install the recede wheel (maturin build)", file=sys.stderr)
    sys.exit(2)

# A step is solved when the QP was (`almost_solved`: met the reduced tolerances, its plan
# applied); the others are failures whose step applied a fallback (shifted plan, clamped LQR).
SOLVED = ("solved", "almost_solved")
TS = 0.005
HORIZON = 20
PLANT_SUBSTEPS = 4  # RK4 steps of the plant per control period, as `recede track`
OFFSET = 0.05  # initial position offset on every joint (rad), as `recede track`
SETTLE = 1.0  # the error before the switch is taken over t >= 1 s
MOVE_TIME = 1.0  # length of the move of the second reference (s)
# The switch is not in the horizon before it happens: for the first steps after it the plan
# still carries the first reference's preview, and the error peaks ~40 ms later. The error is
# reported over the first 0.2 s after the switch and after that.
TRANSIENT = 0.2
MIN_DURATION = 2.0 * (SETTLE + 0.5)
# After 1 s and again once the switch is absorbed, the bound of `recede track` (~1e-5 rad
# reached on the Panda's sine); just after the switch, ten times that.
ERROR_BOUND = 1e-4
TRANSIENT_BOUND = 1e-3


class Plant:
    """The robot's rigid-body dynamics (Pinocchio ABA), RK4 with the torque held over `ts`."""

    def __init__(self, robot: recede.Robot, ts: float, substeps: int) -> None:
        model = pin.buildModelFromUrdf(robot.urdf)
        locked = [i for i in range(1, model.njoints) if model.names[i] not in robot.joint_names]
        if locked:  # at 0, where the registry locks them (Panda fingers, Z1 gripper)
            model = pin.buildReducedModel(model, locked, pin.neutral(model))
        names = [model.names[i] for i in range(1, model.njoints)]
        if names != list(robot.joint_names):
            raise SystemExit(f"joint order differs: recede {robot.joint_names}, Pinocchio {names}")
        self.model = model
        self.data = model.createData()
        self.h = ts / substeps
        self.substeps = substeps

    def _f(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        return pin.aba(self.model, self.data, q, v, tau)

    def step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        model, h = self.model, self.h
        for _ in range(self.substeps):
            a1 = self._f(q, v, tau)
            v2 = v + 0.5 * h * a1
            a2 = self._f(pin.integrate(model, q, 0.5 * h * v), v2, tau)
            v3 = v + 0.5 * h * a2
            a3 = self._f(pin.integrate(model, q, 0.5 * h * v2), v3, tau)
            v4 = v + h * a3
            a4 = self._f(pin.integrate(model, q, h * v3), v4, tau)
            q = pin.integrate(model, q, h / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4))
            v = v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        return q, v


def joint_room(robot: recede.Robot, centre: np.ndarray) -> np.ndarray:
    """Per joint, the distance from `centre` to the nearer position limit, less 10 %."""
    room = 0.9 * np.minimum(centre - robot.lower, robot.upper - centre)
    return np.where(np.isfinite(room), room, np.inf)


def sum_of_sines(robot: recede.Robot, duration: float, ts: float) -> dict[str, np.ndarray]:
    """θ_i(t) = home_i + Σ_m c_i w_m sin(2π f_m t + φ_mi), with v and a exact.

    Each joint's amplitude c_i is 0.3 rad or less: the peak stays 10 % inside the position
    limits and the peak speed under half the velocity limit."""
    t = np.arange(round(duration / ts) + 1) * ts
    freq = np.array([0.3, 0.7, 1.1])  # Hz
    weight = np.array([1.0, 0.5, 0.25]) / 1.75  # Σ weight = 1: |θ - home| <= c
    nv = robot.nv
    phase = np.linspace(0.0, np.pi, nv)[None, :] * np.array([0.0, 1.0, 2.0])[:, None]  # (3, nv)
    omega = 2.0 * np.pi * freq
    peak_speed = float((weight * omega).sum())  # per unit amplitude
    speed = np.where(np.isfinite(robot.velocity_limit), robot.velocity_limit, np.inf)
    amplitude = np.minimum.reduce(
        [np.full(nv, 0.3), joint_room(robot, robot.home), 0.5 * speed / peak_speed]
    )
    arg = omega[None, :, None] * t[:, None, None] + phase[None, :, :]  # (K, 3, nv)
    w = weight[None, :, None] * amplitude[None, None, :]
    theta = robot.home + (w * np.sin(arg)).sum(axis=1)
    v = (w * omega[None, :, None] * np.cos(arg)).sum(axis=1)
    a = -(w * omega[None, :, None] ** 2 * np.sin(arg)).sum(axis=1)
    return {"theta": theta, "v": v, "a": a}


def move(
    start: tuple[np.ndarray, np.ndarray, np.ndarray],
    goal: np.ndarray,
    move_time: float,
    duration: float,
    ts: float,
) -> dict[str, np.ndarray]:
    """The quintic from (θ, v, a) = `start` to `goal` at rest in `move_time`, then held."""
    p0, v0, a0 = start
    tm = move_time
    # θ(s) = Σ c_n s^n on [0, tm]; c0..c2 from the start, c3..c5 from θ(tm) = goal, v = a = 0.
    c0, c1, c2 = p0, v0, 0.5 * a0
    d = goal - (c0 + c1 * tm + c2 * tm**2)
    dv = -(c1 + 2.0 * c2 * tm)
    da = -(2.0 * c2)
    c3 = (10.0 * d - 4.0 * dv * tm + 0.5 * da * tm**2) / tm**3
    c4 = (-15.0 * d + 7.0 * dv * tm - da * tm**2) / tm**4
    c5 = (6.0 * d - 3.0 * dv * tm + 0.5 * da * tm**2) / tm**5
    t = np.minimum(np.arange(round(duration / ts) + 1) * ts, tm)[:, None]
    theta = c0 + c1 * t + c2 * t**2 + c3 * t**3 + c4 * t**4 + c5 * t**5
    v = c1 + 2 * c2 * t + 3 * c3 * t**2 + 4 * c4 * t**3 + 5 * c5 * t**4
    a = 2 * c2 + 6 * c3 * t + 12 * c4 * t**2 + 20 * c5 * t**3
    return {"theta": theta, "v": v, "a": a}


def reference(samples: dict[str, np.ndarray], robot: recede.Robot, ts: float) -> recede.Reference:
    q = np.array([robot.configuration(theta) for theta in samples["theta"]])
    return recede.Reference(q, samples["v"], samples["a"], ts=ts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robot", default="panda", help="registry robot, default panda")
    parser.add_argument("--duration", type=float, default=4.0, help="run length (s), default 4")
    args = parser.parse_args(argv)
    if not args.duration >= MIN_DURATION:
        parser.error(f"--duration must be at least {MIN_DURATION:g} s")

    robot = recede.Robot(args.robot)
    plant = Plant(robot, TS, PLANT_SUBSTEPS)
    steps = round(args.duration / TS)
    switch = steps // 2  # the step the second reference starts at
    first = sum_of_sines(robot, args.duration, TS)
    tracker = recede.Tracker(robot, reference(first, robot, TS), ts=TS, horizon=HORIZON)

    # The new posture: a quarter of each joint's room from home, alternating sides.
    sign = np.where(np.arange(robot.nv) % 2 == 0, 1.0, -1.0)
    goal = robot.home + sign * np.minimum(0.25 * joint_room(robot, robot.home), 0.4)
    start = (first["theta"][switch], first["v"][switch], first["a"][switch])
    second = move(start, goal, MOVE_TIME, (steps - switch) * TS, TS)
    for name, samples in (("reference 1", first), ("reference 2", second)):
        theta = samples["theta"]
        if not ((theta >= robot.lower) & (theta <= robot.upper)).all():
            print(f"{name} leaves the position limits", file=sys.stderr)
            return 1

    q = robot.configuration(first["theta"][0] + OFFSET)
    v = first["v"][0].copy()
    theta_ref = np.vstack([first["theta"][:switch], second["theta"]])
    error = np.empty(steps)
    statuses: collections.Counter[str] = collections.Counter()
    prepared = 0
    for k in range(steps):
        if k == switch:
            # From step k on, the new reference's t = 0 is this step.
            prepared = tracker.set_reference(reference(second, robot, TS))
            if tracker.steps < steps:
                print(f"the tracker covers {tracker.steps} steps, {steps} needed", file=sys.stderr)
                return 1
        error[k] = np.abs(q - robot.configuration(theta_ref[k])).max()
        tau = tracker.step(q, v)
        statuses[tracker.stats["status"]] += 1
        q, v = plant.step(q, v, tau)

    t = np.arange(steps) * TS
    k_all = np.arange(steps)
    transient_end = switch + round(TRANSIENT / TS)
    before = float(error[(t >= SETTLE - 1e-12) & (k_all < switch)].max())
    transient = float(error[switch:transient_end].max())
    after = float(error[transient_end:].max())
    solved = sum(statuses[name] for name in SOLVED) == steps
    print(
        f"{robot.name}: {robot.nv} joints, Ts = {TS} s, N = {HORIZON}, {steps} steps, plant "
        f"Pinocchio ABA + RK4 ({PLANT_SUBSTEPS} substeps), offset {OFFSET} rad"
    )
    print(
        "  reference 1: sum of 3 sines (0.3, 0.7, 1.1 Hz), max |θ - home| "
        + " ".join(f"{x:.3f}" for x in np.abs(first["theta"] - robot.home).max(axis=0))
        + " rad"
    )
    print(
        f"  reference 2 from step {switch} (t = {switch * TS:g} s): {MOVE_TIME:g} s quintic "
        "move to " + " ".join(f"{x:.3f}" for x in goal) + " rad, then held"
    )
    print(f"  set_reference: {prepared} stages prepared again")
    print(f"  max tracking error, {SETTLE:g} s <= t < switch:            {before:.3e} rad")
    print(f"  max tracking error, first {TRANSIENT:g} s after the switch: {transient:.3e} rad")
    print(f"  max tracking error, after that:                {after:.3e} rad")
    print(f"  final error {error[-1]:.1e} rad; status: {dict(statuses)}")
    ok = solved and max(before, after) <= ERROR_BOUND and transient <= TRANSIENT_BOUND
    if not ok:
        print(
            f"FAILED: error above {ERROR_BOUND:g} rad ({TRANSIENT_BOUND:g} rad right after the "
            "switch) or a step not solved",
            file=sys.stderr,
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
