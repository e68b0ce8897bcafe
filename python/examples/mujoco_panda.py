"""The Franka Panda simulated by MuJoCo, driven by `recede.Tracker` at 200 Hz.

Shows that the tracker's torques work on a plant that is not recede's own: MuJoCo's model is
built from the same URDF as `recede.Robot("panda")` (visual and collision meshes dropped,
the URDF's inertials kept as they are, the two finger joints made fixed as the registry locks
them at 0, a torque motor on each of the 7 arm joints), checked against Pinocchio before the
run (mass matrix and bias forces at random states), then stepped with RK4 while the tracker
follows `recede.Reference.sine(robot)` around `robot.home` (Ts = 5 ms, N = 20, the URDF's
limits in the QP).

Run (from the repository root, in the venv with the `recede` wheel installed):

    python python/examples/mujoco_panda.py                   # 3 s, plot in runs/mujoco_panda/
    python python/examples/mujoco_panda.py --duration 5 --offset 0.1 --plot /tmp/q.png
    python python/examples/mujoco_panda.py --no-plot --save-xml /tmp/panda.xml
    python python/examples/mujoco_panda.py --robot ur5     # any example-robot-data arm
    python python/examples/mujoco_panda.py --mass-scale 1.2 --damping 0.5 --frictionloss 0.2 \
        --armature 0.05 --offset-free                          # a plant the model is not

With `--mass-scale`, `--damping`, `--armature` or `--frictionloss` MuJoCo's plant gets effects
recede's model lacks (after the model check, which is on the exact arm): every body's mass and
inertia scaled, joint damping, rotor inertia, and MuJoCo's dry friction (a constraint with
true stick-slip, not recede's smooth model). `--offset-free` runs the tracker with its Kalman
filter and disturbance state, measuring positions only (MuJoCo's `qpos`), and its estimate of
the rotor inertia the model lacks (`--no-armature-estimate` leaves it out). `--model-armature`
gives the tracker's model a rotor inertia that MuJoCo's plant has too, `--model-damping` and
`--model-frictionloss` joint friction (which the tracker compensates). `--delay` applies each
torque one period late; `--model-delay` also tells the tracker (`Tracker(model_delay=True)`).

Prints the model check, the max tracking error over t >= 1 s and the solver statuses. Exit
code 0 when the error is within the bound (1e-4 rad, or `--error-bound`) and every step was
solved, 1 otherwise, 2 when MuJoCo (or another dependency) is missing.
"""

from __future__ import annotations

import argparse
import collections
import os
import pathlib
import sys
import xml.etree.ElementTree as ET

import numpy as np

MUJOCO_PIN = "4.1.0"

try:
    import mujoco
except ImportError:
    print(f"mujoco_panda.py needs MuJoCo: pip install mujoco=={MUJOCO_PIN}", file=sys.stderr)
    sys.exit(2)
try:
    import pinocchio as pin
except ImportError:
    print(
        "the model check needs Pinocchio: pip install -r python/requirements.txt", file=sys.stderr
    )
    sys.exit(2)
try:
    import recede
except ImportError:
    print("recede is not installed: pip install the recede wheel (maturin build)", file=sys.stderr)
    sys.exit(2)

# A step is solved when the QP was (`almost_solved`: met the reduced tolerances, its plan
# applied); the others are failures whose step applied a fallback (shifted plan, clamped LQR).
SOLVED = ("solved", "almost_solved")
TS = 0.005  # control period (s): 200 Hz
HORIZON = 20
# MuJoCo's step: 1 ms, 5 per control period. The tracker holds each torque for the whole
# period (zero-order hold), so the step must divide Ts for every torque to act exactly Ts;
# RK4 at 1 ms integrates the arm's dynamics to within 1e-10 rad per period of 0.1 ms steps
# (random states, |v| <= 1 rad/s, 30 % of the effort limits), far below the 1e-5 rad the
# controller tracks to: the plant is as exact as recede's own (RK4, 4 substeps per period).
SIM_DT = 0.001
SUBSTEPS = round(TS / SIM_DT)
SETTLE = 1.0  # the tracking error is taken over t >= 1 s, as `recede track` does
ERROR_BOUND = 1e-4  # rad; `recede track --robot panda` reaches ~1e-5
# MuJoCo's and Pinocchio's algorithms are both exact recursions in float64 on the same
# parameters: they differ only by rounding (~1e-15 relative) and by MuJoCo's principal-axis
# form of each inertia (an eigendecomposition, exact to rounding). A modelling difference
# (an inertia lost in fusing, a default armature of 0.01 kg·m², a rotated frame) is 1e-4
# relative or more. 1e-10 sits five orders of magnitude from both.
MODEL_TOLERANCE = 1e-10


def strip_urdf(urdf: str, moving: list[str]) -> str:
    """The URDF text without meshes, every joint not in `moving` made fixed.

    A joint fixed at its origin is the joint locked at 0, which is what the registry locks the
    Panda's fingers at (Pinocchio's reduced model merges the locked bodies' inertias into their
    parent the same way)."""
    root = ET.fromstring(urdf)
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for element in link.findall(tag):
                link.remove(element)
    for joint in root.iter("joint"):
        if joint.get("type") == "fixed" or joint.get("name") in moving:
            continue
        joint.set("type", "fixed")
        for tag in ("axis", "limit", "mimic", "dynamics", "safety_controller", "calibration"):
            for element in joint.findall(tag):
                joint.remove(element)
    return ET.tostring(root, encoding="unicode")


def build_model(urdf_path: str, moving: list[str]) -> tuple[mujoco.MjModel, mujoco.MjSpec]:
    """MuJoCo's model of the URDF: its inertials only, torque motors on the `moving` joints."""
    urdf = pathlib.Path(urdf_path).read_text(encoding="utf-8")
    spec = mujoco.MjSpec.from_string(strip_urdf(urdf, moving))
    # The URDF's inertials exactly: never computed from geoms, never "balanced", never bounded.
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.compiler.balanceinertia = False
    spec.compiler.boundmass = 0.0
    spec.compiler.boundinertia = 0.0
    spec.option.gravity = np.array([0.0, 0.0, -9.81])
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.option.timestep = SIM_DT
    for joint in spec.joints:
        # The rigid-body dynamics alone, as in Pinocchio's ABA/RNEA and recede's model: the
        # URDF's <dynamics damping> becomes MuJoCo damping on import, and MuJoCo's position
        # limits would act as soft contacts; the tracker keeps q inside the limits itself.
        joint.damping = np.zeros(3)
        joint.stiffness = np.zeros(3)
        joint.armature = 0.0
        joint.frictionloss = 0.0
        joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    for name in moving:
        motor = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        motor.set_to_motor()  # force = gear * ctrl, gear 1: ctrl is the joint torque
        motor.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        # The joint's actuator force stays clamped at the URDF effort limit (the importer's
        # actuatorfrcrange), as a real drive's; the QP keeps the torques inside it.
    return spec.compile(), spec


def add_effects(spec: mujoco.MjSpec, moving: list[str], args: argparse.Namespace) -> mujoco.MjModel:
    """The plant: `spec` with the effects recede's model lacks (on the moving joints)."""
    for body in spec.bodies:
        if body.name != "world":
            body.mass *= args.mass_scale
            body.inertia = np.asarray(body.inertia) * args.mass_scale
    for joint in spec.joints:
        if joint.name in moving:
            joint.damping = np.array([args.damping + args.model_damping, 0.0, 0.0])
            joint.armature = args.armature + args.model_armature
            joint.frictionloss = args.frictionloss + args.model_frictionloss
    return spec.compile()


def describe(model: mujoco.MjModel) -> str:
    """One line per property the brief of this plant fixes."""
    limited = [model.joint(i).name for i in range(model.njnt) if model.jnt_limited[i]]
    return "\n".join(
        [
            f"  nq = {model.nq}, nv = {model.nv}, nu = {model.nu}, bodies {model.nbody - 1}, "
            f"geoms {model.ngeom}, equality constraints {model.neq}",
            f"  gravity {model.opt.gravity.tolist()}, integrator "
            f"{mujoco.mjtIntegrator(model.opt.integrator).name}, timestep {model.opt.timestep} s "
            f"x {SUBSTEPS} per control period",
            f"  max |armature| {np.abs(model.dof_armature).max():g}, |damping| "
            f"{np.abs(model.dof_damping).max():g}, |frictionloss| "
            f"{np.abs(model.dof_frictionloss).max():g}, limited joints: {limited or 'none'}",
            f"  motors: gear {sorted(set(model.actuator_gear[:, 0].tolist()))}, ctrl limited: "
            f"{bool(model.actuator_ctrllimited.any())}, joint force clamped: "
            f"{bool(model.jnt_actfrclimited.all())} at the URDF effort "
            f"{model.jnt_actfrcrange[:, 1].tolist()} N·m",
        ]
    )


def check_model(
    model: mujoco.MjModel, robot: recede.Robot, configurations: int, seed: int
) -> float:
    """Max relative difference of M(q) and the bias forces C(q, v) v + g(q) between MuJoCo
    and Pinocchio (and recede's own model) at `configurations` random states."""
    pin_model = pin.buildModelFromUrdf(robot.urdf)
    locked = [i for i in range(1, pin_model.njoints) if pin_model.names[i] not in robot.joint_names]
    if locked:
        pin_model = pin.buildReducedModel(pin_model, locked, pin.neutral(pin_model))
    pin_data = pin_model.createData()
    names = [pin_model.names[i] for i in range(1, pin_model.njoints)]
    mj_names = [model.joint(i).name for i in range(model.njnt)]
    if not names == mj_names == list(robot.joint_names):
        raise SystemExit(
            f"joint order differs: recede {robot.joint_names}, Pinocchio {names}, MuJoCo {mj_names}"
        )

    rng = np.random.default_rng(seed)
    data = mujoco.MjData(model)
    # Continuous joints have no position limits: a turn either way covers them.
    lower = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    upper = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    speed = np.where(np.isfinite(robot.velocity_limit), robot.velocity_limit, 2.0)
    worst = {
        "M vs pin.crba": 0.0,
        "bias vs pin.rnea": 0.0,
        "M vs recede": 0.0,
        "bias vs recede": 0.0,
    }
    mass = np.zeros((model.nv, model.nv))
    for _ in range(configurations):
        theta = rng.uniform(lower, upper)
        v = rng.uniform(-speed, speed)
        data.qpos[:] = theta
        data.qvel[:] = v
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, mass)
        q = robot.configuration(theta)
        pin_mass = pin.crba(pin_model, pin_data, q)
        pin_mass = np.triu(pin_mass) + np.triu(pin_mass, 1).T  # crba fills the upper triangle
        pin_bias = pin.rnea(pin_model, pin_data, q, v, np.zeros(model.nv))
        ours = recede.linearize(robot, q=theta, v=v)
        ours_bias = ours["C"] @ v + ours["g"]
        for key, mine, theirs in (
            ("M vs pin.crba", mass, pin_mass),
            ("bias vs pin.rnea", data.qfrc_bias, pin_bias),
            ("M vs recede", mass, ours["M"]),
            ("bias vs recede", data.qfrc_bias, ours_bias),
        ):
            relative = np.abs(mine - theirs).max() / np.abs(theirs).max()
            worst[key] = max(worst[key], float(relative))
    print(
        f"model check at {configurations} random states "
        f"(max relative difference, tolerance {MODEL_TOLERANCE:g}):"
    )
    print("  " + ", ".join(f"{key} {value:.1e}" for key, value in worst.items()))
    return max(worst.values())


def plot(
    path: pathlib.Path,
    t: np.ndarray,
    q: np.ndarray,
    q_ref: np.ndarray,
    names: list[str],
    robot_name: str,
) -> None:
    """One row per joint: q and the reference (left), |q - q_ref| on a log scale (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = len(names)
    fig, axes = plt.subplots(
        rows, 2, sharex=True, figsize=(11, 1.5 * rows + 0.8), width_ratios=(3, 2), squeeze=False
    )
    error = np.maximum(np.abs(q - q_ref), 1e-12)
    for j in range(rows):
        left, right = axes[j]
        left.plot(t, q_ref[:, j], color="0.6", lw=2.5, label="reference")
        left.plot(t, q[:, j], color="C0", lw=1.0, label="MuJoCo")
        left.set_ylabel(f"{names[j]}\n[rad]", fontsize=8)
        right.semilogy(t, error[:, j], color="C3", lw=0.8)
        right.axhline(ERROR_BOUND, color="k", lw=0.6, ls="--")
        right.axvline(SETTLE, color="0.5", lw=0.6, ls=":")
        for ax in (left, right):
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=8)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[0, 0].set_title("q vs reference", fontsize=10)
    axes[0, 1].set_title(f"|q - q_ref| [rad] (dashed: {ERROR_BOUND:g})", fontsize=10)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle(
        f"{robot_name} in MuJoCo, recede.Tracker at 200 Hz (Ts = 5 ms, N = 20, URDF limits)"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=3.0, help="simulated time (s), default 3")
    parser.add_argument(
        "--offset",
        type=float,
        default=0.05,
        help="initial offset on every joint (rad), default 0.05",
    )
    parser.add_argument(
        "--plot",
        type=pathlib.Path,
        default=None,
        help="PNG of q vs the reference, default runs/mujoco_ROBOT/positions.png",
    )
    parser.add_argument("--no-plot", action="store_true", help="do not write the plot")
    parser.add_argument(
        "--save-xml",
        type=pathlib.Path,
        help="write MuJoCo's model (MJCF, 6 significant digits) to this file, to read",
    )
    parser.add_argument(
        "--check-states", type=int, default=5, help="random states of the model check"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--robot",
        default="panda",
        help="registry robot (recede.robots()) to simulate instead of the Panda, e.g. ur5",
    )
    effects = parser.add_argument_group("plant effects recede's model lacks")
    effects.add_argument("--mass-scale", type=float, default=1.0, help="every body's mass and inertia x S")
    effects.add_argument("--damping", type=float, default=0.0, help="joint damping (N·m·s/rad)")
    effects.add_argument("--armature", type=float, default=0.0, help="rotor inertia (kg·m²)")
    effects.add_argument("--frictionloss", type=float, default=0.0, help="MuJoCo dry friction (N·m)")
    effects.add_argument(
        "--delay",
        action="store_true",
        help="MuJoCo applies each torque one period late (the first also in period 0)",
    )
    parser.add_argument(
        "--model-armature",
        type=float,
        default=0.0,
        help="rotor inertia the tracker's model knows (kg·m²); MuJoCo's plant has it too",
    )
    parser.add_argument(
        "--model-damping",
        type=float,
        default=0.0,
        help="joint damping the tracker's model knows (N·m·s/rad); MuJoCo's plant has it too",
    )
    parser.add_argument(
        "--model-frictionloss",
        type=float,
        default=0.0,
        help="dry friction the tracker's model knows (N·m, its model_friction); MuJoCo's "
        "plant has it too, as frictionloss",
    )
    parser.add_argument(
        "--model-delay",
        action="store_true",
        help="the tracker knows the one-period delay (its model_delay); MuJoCo's plant has it too",
    )
    parser.add_argument(
        "--offset-free",
        action="store_true",
        help="the tracker's Kalman filter with a disturbance state, positions measured, and "
        "its estimate of the rotor inertia the model lacks",
    )
    parser.add_argument(
        "--no-armature-estimate",
        action="store_true",
        help="with --offset-free: leave the model's inertia as it is (estimate_armature=False)",
    )
    parser.add_argument(
        "--error-bound", type=float, default=ERROR_BOUND, help=f"rad, default {ERROR_BOUND:g}"
    )
    args = parser.parse_args(argv)
    for name in (
        "damping",
        "armature",
        "frictionloss",
        "model_armature",
        "model_damping",
        "model_frictionloss",
    ):
        if not getattr(args, name) >= 0.0:
            parser.error(f"--{name} must be >= 0")
    if not args.mass_scale > 0.0:
        parser.error("--mass-scale must be > 0")
    if not args.duration > SETTLE:
        parser.error(f"--duration must be longer than {SETTLE:g} s (the error is taken after it)")
    if not args.no_plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print(
                "the plot needs matplotlib: pip install matplotlib==3.11.2 (or --no-plot)",
                file=sys.stderr,
            )
            return 2
    robot = recede.Robot(args.robot)
    if robot.dynamics != "pinocchio":
        print(f"{robot.name} has no URDF arm for MuJoCo; pick an example-robot-data arm", file=sys.stderr)
        return 2
    # A joint made fixed in the URDF stays at its origin: only joints locked at 0 can be.
    off_zero = {name: value for name, value in robot.locked.items() if value != 0.0}
    if off_zero:
        print(f"{robot.name} locks joints away from 0 ({off_zero}): not handled here", file=sys.stderr)
        return 2
    moving = list(robot.joint_names)
    model, spec = build_model(robot.urdf, moving)
    print(
        f"MuJoCo {mujoco.__version__}: {os.path.normpath(robot.urdf)}, "
        f"meshes dropped, locked joints fixed ({', '.join(robot.locked) or 'none'})"
    )
    print(describe(model))
    if args.save_xml:
        args.save_xml.write_text(spec.to_xml(), encoding="utf-8")
        print(f"  MJCF: {args.save_xml}")
    extras = {
        "armature": model.dof_armature,
        "damping": model.dof_damping,
        "frictionloss": model.dof_frictionloss,
        "stiffness": model.jnt_stiffness,
        "joint limits": model.jnt_limited,
    }
    present = [name for name, values in extras.items() if np.any(values)]
    if present or model.neq or model.ngeom or model.nu != len(moving):
        print(f"MuJoCo's model is not the rigid-body model alone: {present}", file=sys.stderr)
        return 1
    worst = check_model(model, robot, args.check_states, args.seed)
    if not worst <= MODEL_TOLERANCE:
        print(
            f"MuJoCo's model differs from Pinocchio's by {worst:.1e} > {MODEL_TOLERANCE:g}: "
            "not the same arm",
            file=sys.stderr,
        )
        return 1

    changed = (
        args.mass_scale,
        args.damping + args.model_damping,
        args.armature + args.model_armature,
        args.frictionloss + args.model_frictionloss,
    ) != (1.0, 0, 0, 0)
    if changed:
        model = add_effects(spec, moving, args)
        print(
            f"  plant: masses x {args.mass_scale:g}, damping "
            f"{args.damping + args.model_damping:g} N·m·s/rad ({args.model_damping:g} of it in the "
            f"tracker's model), armature {args.armature + args.model_armature:g} kg·m² "
            f"({args.model_armature:g} of it in the model), dry friction "
            f"{args.frictionloss + args.model_frictionloss:g} N·m ({args.model_frictionloss:g} of "
            "it in the model)"
        )
    reference = recede.Reference.sine(robot, duration=args.duration, ts=TS)
    tracker = recede.Tracker(
        robot,
        reference,
        ts=TS,
        horizon=HORIZON,
        offset_free=args.offset_free,
        estimate_armature=not args.no_armature_estimate,
        model_armature=args.model_armature,
        model_damping=args.model_damping,
        model_friction=args.model_frictionloss,
        model_delay=args.model_delay,
    )
    delayed = args.delay or args.model_delay
    if delayed:
        known = "known" if args.model_delay else "not known"
        print(f"  plant: each torque applied one period late ({known} to the tracker)")
    nominal = reference.sample(robot, ts=TS)
    steps = round(args.duration / TS)  # as `recede track`: 600 steps for 3 s
    if tracker.steps < steps:
        print(f"the tracker covers {tracker.steps} steps, {steps} needed", file=sys.stderr)
        return 1
    data = mujoco.MjData(model)
    data.qpos[:] = nominal["theta"][0] + args.offset
    data.qvel[:] = nominal["v"][0]
    mujoco.mj_forward(model, data)

    t = np.arange(steps) * TS
    q_log = np.empty((steps, model.nq))
    tau_log = np.empty((steps, model.nu))
    statuses: collections.Counter[str] = collections.Counter()
    applied: collections.Counter[str] = collections.Counter()
    constraint_rows = 0
    sent = None
    for k in range(steps):
        theta = data.qpos.copy()
        v = data.qvel.copy()
        q_log[k] = theta
        # MuJoCo's hinge angle is recede's joint coordinate; a continuous joint's configuration
        # is (cos θ, sin θ) in recede.
        q = theta if robot.nq == robot.nv else robot.configuration(theta)
        # Offset-free: positions measured only (the filter estimates v).
        tau = tracker.step(q) if args.offset_free else tracker.step(q, v)
        stats = tracker.stats
        statuses[stats["status"]] += 1
        applied[stats["applied"]] += 1
        tau_log[k] = tau
        # A delayed plant runs on the torque sent a step before (the first one also now).
        data.ctrl[:] = sent if delayed and sent is not None else tau
        sent = tau
        for _ in range(SUBSTEPS):
            mujoco.mj_step(model, data)
        constraint_rows = max(constraint_rows, data.nefc)

    q_ref = nominal["theta"][:steps]
    error = np.abs(q_log - q_ref)
    settled = t >= SETTLE - 1e-12
    max_error = float(error[settled].max()) if settled.any() else float("nan")
    effort = robot.effort_limit
    saturated = int((np.abs(tau_log) > effort * (1 + 1e-9)).any(axis=1).sum())
    inside = bool(((q_log >= robot.lower) & (q_log <= robot.upper)).all())
    # With model_delay the first step sends the reference's torque without a solve.
    nominal_steps = statuses["nominal"] if args.model_delay else 0
    solved = sum(statuses[name] for name in SOLVED) + nominal_steps == steps
    print(
        f"{robot.name} in MuJoCo: {robot.nv} joints, Ts = {TS} s, N = {HORIZON}, {steps} steps "
        f"({steps * TS:g} s), sine {robot.default_amplitude} rad at {robot.default_frequency} Hz, "
        f"offset {args.offset} rad"
    )
    print(f"  max tracking error (t >= {SETTLE:g} s): {max_error:.3e} rad (bound {args.error_bound:g})")
    print(
        f"  RMS error per joint (t >= {SETTLE:g} s): "
        + " ".join(f"{x:.2e}" for x in np.sqrt((error[settled] ** 2).mean(axis=0)))
    )
    estimate = tracker.estimate
    if args.offset_free and not args.no_armature_estimate and estimate is not None:
        print(
            "  armature estimate (kg·m²): "
            + " ".join(f"{x:.3g}" for x in estimate["armature"])
            + f" (the model lacks {args.armature:g} on every joint)"
        )
    print(
        f"  max |tau| / effort limit: {np.abs(tau_log / effort).max():.3f}; "
        f"steps beyond the limit: {saturated}"
    )
    print(
        f"  positions inside the URDF limits: {'yes' if inside else 'NO'}; "
        f"MuJoCo constraint rows: {constraint_rows}"
    )
    print(
        f"  status: {dict(statuses)}; applied: {dict(applied)}; "
        f"every step solved: {'yes' if solved else 'NO'}"
    )
    if not args.no_plot:
        if args.plot is None:
            args.plot = pathlib.Path(f"runs/mujoco_{robot.name}/positions.png")
        plot(args.plot, t, q_log, q_ref, moving, robot.name)
        print(f"  plot: {args.plot}")
    ok = solved and max_error <= args.error_bound
    if not ok:
        print(
            "FAILED: "
            + ("error bound missed" if not max_error <= args.error_bound else "a step was not solved"),
            file=sys.stderr,
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
