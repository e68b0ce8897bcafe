"""Type stubs of recede's native module (the Rust core, through pyo3).

Arrays are NumPy float64; inputs may be anything `numpy.asarray` accepts. `K` is a number
of samples or stages, `N` the horizon, `nq`/`nv` the configuration/tangent sizes
(`nq = nv` for revolute and prismatic joints), `nx = 2 nv`, `nu = nv`.
"""

from collections.abc import Mapping, Sequence
from os import PathLike
from typing import Any, Literal, TypedDict

import numpy as np
import numpy.typing as npt

__version__: str

ArrayLike = npt.ArrayLike
Array = npt.NDArray[np.float64]

class Error(ValueError):
    """Every error of recede: bad input, an unknown robot, a missing package, a failed step.

    The message is the Rust error's: what is wrong and how to fix it."""

def robots() -> list[str]:
    """Names of the registry robots (`recede robots`), with those of `$RECEDE_REGISTRY`'s file."""

class Robot:
    """An arm: the urdf-rs model (joints, limits) and its dynamics (Pinocchio, or the
    closed-form model of `planar_2link` and `joint_1dof`).

    `Robot(name)` loads a registry robot (`recede.robots()`), with the registry's locked
    joints, home and reference defaults."""

    name: str
    """Registry name, or the URDF's robot name."""
    urdf: str
    """Path of the URDF file."""
    joint_names: list[str]
    """The moving joints, in the order of every array (`nv` names)."""
    nq: int
    nv: int
    home: Array
    """Home joint coordinates (`nv`): the registry's, else `home=` of `from_urdf`, else 0
    where that leaves a tenth of the joint's range on both sides and mid-range where not."""
    lower: Array
    """Lower position limits (`nv`; `-inf` where there is none)."""
    upper: Array
    velocity_limit: Array
    """Velocity limits (`nv`, rad/s or m/s; `inf` where there is none)."""
    effort_limit: Array
    """Torque limits (`nv`, N·m or N; `inf` where there is none)."""
    locked: dict[str, float]
    """Joints locked out of the model (the registry's and `lock=`): name → position."""
    dynamics: str
    """`"pinocchio"`, or the registry name of the closed-form model (`"planar_2link"`,
    `"joint_1dof"`)."""
    default_amplitude: float
    """The reference amplitude of `recede track` for this robot (rad)."""
    default_frequency: float
    """The reference frequency of `recede track` for this robot (Hz)."""

    def __init__(self, name: str) -> None: ...
    @staticmethod
    def from_urdf(
        path: str | PathLike[str],
        lock: Mapping[str, float] | Sequence[str] | None = None,
        home: ArrayLike | None = None,
    ) -> Robot:
        """Any fixed-base URDF; `lock` fixes joints (a name → position map, or names locked
        at 0); `home` (`nv`) is the position the sine and minimum-jerk references move
        around."""
    def neutral(self) -> Array:
        """Pinocchio's neutral configuration (`nq`)."""
    def configuration(self, theta: ArrayLike) -> Array:
        """The configuration (`nq`) of joint coordinates `theta` (`nv`)."""

class Reference:
    """A joint reference: samples every `ts` seconds, or the sine / minimum-jerk of
    `recede track`.

    From samples, `q` is `(K, nv)` joint coordinates (or `(K, nq)` configurations); the
    path between and beyond the samples is the natural cubic spline through them (`θ̈ = 0`
    at both ends), and its derivatives give `v` and `a` where they are not given; past the
    last sample the path holds it at rest. A tracker on a reference of duration `T` runs
    `round(T / ts)` steps, its horizon reaching `N` steps past `T`."""

    ts: float
    """Sampling period of the samples, or of `sine`/`minjerk` (s)."""
    duration: float
    """Length of the reference (s): `(K − 1) ts` from samples."""
    kind: Literal["samples", "sine", "minjerk"]

    def __init__(
        self,
        q: ArrayLike,
        v: ArrayLike | None = None,
        a: ArrayLike | None = None,
        *,
        ts: float,
    ) -> None: ...
    @staticmethod
    def sine(
        robot: Robot,
        amplitude: float | None = None,
        frequency: float | None = None,
        duration: float = 3.0,
        ts: float = 0.005,
    ) -> Reference:
        """`θ_i(t) = home_i + a_i sin(2π f t)`, `a_i` clipped to each joint's range (2 %
        margin). `None`: the robot's defaults (`Robot.default_amplitude`, 0.3 rad and 0.5 Hz
        for a bare URDF)."""
    @staticmethod
    def minjerk(
        robot: Robot,
        amplitude: float | None = None,
        frequency: float | None = None,
        duration: float = 3.0,
        ts: float = 0.005,
    ) -> Reference:
        """Minimum-jerk moves home → home + a → home − a → home, each `1 / (2f)` long."""
    def sample(self, robot: Robot, ts: float | None = None, nodes: int | None = None) -> dict[str, Array]:
        """The reference at `t_k = k ts`, `k < nodes` (default: `round(duration / ts) + 1`):
        `t (K,)`, `theta (K, nv)`, `q (K, nq)`, `v (K, nv)`, `a (K, nv)`."""

class Stats(TypedDict):
    k: int
    solver: str
    status: str
    applied: str
    iterations: int
    active_constraints: int
    slack: float
    step_us: float
    linearize_us: float
    zoh_us: float
    build_us: float
    solve_us: float
    wait_us: float
    sqp_iterations: int

class Estimate(TypedDict):
    k: int
    q: Array
    v: Array
    disturbance: Array

class Tracker:
    """The LTV MPC tracker of `recede track`, stepped by your loop: measure → `step` →
    apply.

    `constraints`: `"urdf"` (the robot's limits in a QP every step) or `"none"`;
    `solver`: `"condensed"` or `"riccati"` (without limits; default condensed);
    `weights`: `{"position": w_q, "velocity": w_v, "torque": w_tau}`, each a number or one
    per joint (defaults 1e4, 30, 50; the torque weight is divided by each joint's effort
    limit squared, as in `recede track`); `terminal`: `"q"` or `"dare"`; `first_stage`:
    `"measured"` (relinearize at the measured state) or `"nominal"` (default: measured with
    limits, nominal without); `prefetch`: prepare the entering stages on a second thread.

    The estimator, as `recede track --offset-free --measure --kf-*`: `offset_free` runs a
    Kalman filter that estimates a joint-torque disturbance (a random walk) with the state,
    and the controller cancels it, so a constant unmodelled torque leaves no steady error;
    `measure`: `"position"` (encoders; the filter estimates the velocities; the default
    with `offset_free`) or `"state"` (without `offset_free`: no filter, the state is used
    as measured, the default); `kf_position_noise` `σ_q` (rad, default 1e-5),
    `kf_velocity_noise` `σ_v` (rad/s, 1e-3, with `measure="state"`),
    `kf_acceleration_noise` `σ_a` (rad/s², 0.3), `kf_disturbance_rate` `σ_d` (rad/s²/√s,
    30, with `offset_free`: the random walk of the acceleration the disturbance causes, its
    torque covariance per step `σ_d² Ts³ B_v⁻¹ B_v⁻ᵀ ≈ σ_d² Ts M M` from the velocity rows
    `B_v` of the stage's `B`); each finite and > 0. `model_armature`: the rotor inertia
    (kg·m²) of the tracker's model's joints (URDFs have no place for it), as
    `recede track --model-armature`. `model_damping` (N·m·s/rad) and `model_friction`
    (N·m): joint friction the model knows, compensated on top of each solve
    (`b v̄ + f_c tanh(v̄* / 1e-3)`, `v̄` the planned and `v̄*` the reference's velocity over
    the period), as `--model-damping`, `--model-friction`. Each of the three is one number
    for every joint or a sequence of one per joint (`nv`, in model order); `None` is zero;
    `model_damping` and `model_friction` also take `"urdf"`, each joint's
    `<dynamics damping friction>` from the robot's URDF.
    `model_delay=True`: the loop applies each torque one period late (what `step` returns at
    step `k` drives period `k + 1`), as `recede track --model-delay`. Each step predicts the
    state at the end of the current period under the torque returned before and plans the
    next period from there; the first step returns the reference's own torque `τ*_0` (the
    plant holds it through two periods), and `prediction` then refuses until the next step.
    Along the nominal only (`linearize="nominal"`).

    `linearize`, as `recede track --linearize`: `"nominal"` (every stage along the
    reference), `"rti"` (real-time iteration: every stage, every step, along the last plan
    shifted by one period, then one QP; `prepare()` after a step does that work before the
    next measurement) or `"sqp"` (the same iterated until no input of the plan moves by more
    than `sqp_tolerance` N·m and no state by more than it, at most `sqp_iterations` QPs).
    Along the plan `prefetch` runs each stage's ZOH on a second thread while the step
    linearizes the next; `plan_defect`: `"exp-euler"` (the default) or `"rk4"` (each stage
    the RK4 map of `substeps` steps with its exact derivatives), as `--plan-defect`.
    `limit_margin` backs the soft position and velocity limits off by that fraction of each
    limit: 0.02 by default, 0.05 with `offset_free` (as `--limit-margin`).

    `step` releases the GIL while the Rust core works. A call that uses the tracker itself
    (`step`, `set_reference`, `push_reference`, `reset`, `prediction`) while another thread
    is inside one is refused with `recede.Error`; `k`, `steps` and `stats` read what the
    last finished call left, at any time."""

    robot: Robot
    ts: float
    horizon: int
    k: int
    """The next step (0 after construction or `reset`)."""
    steps: int
    """Steps the reference covers now: `step` works while `k < steps`. A reference of
    duration `T` covers `round(T / ts)` steps, as many as `recede track --duration T` runs;
    each pushed sample one more."""
    stats: Stats
    """What the last step did (empty before the first)."""
    prediction: dict[str, Array]
    """The plan of the last step over the horizon: `t (N,)`, `q (N, nq)`, `v (N, nv)`
    (states at steps `k+1 … k+N`), `u (N, nv)` (inputs at steps `k … k+N−1`); with
    `model_delay`, `k` is the step after the last (the period its torque drives)."""
    estimate: Estimate | None
    """What the estimator made of the last step's measurement: `None` without estimator
    (and before the first step), else `k`, `q` (`nq`, the estimated configuration), `v`
    (`nv`) and `disturbance` (`nv`, the estimated joint-torque disturbance in N·m; zeros
    without `offset_free`)."""

    def __init__(
        self,
        robot: Robot,
        reference: Reference,
        ts: float = 0.005,
        horizon: int = 20,
        constraints: Literal["urdf", "none"] = "urdf",
        solver: Literal["condensed", "riccati"] | None = None,
        weights: Mapping[str, float | ArrayLike] | None = None,
        terminal: Literal["q", "dare"] = "q",
        first_stage: Literal["measured", "nominal"] | None = None,
        prefetch: bool = False,
        substeps: int = 4,
        defect: bool = True,
        limit_margin: float | None = None,
        torque_rate: float | None = None,
        offset_free: bool = False,
        measure: Literal["position", "state"] | None = None,
        kf_position_noise: float = 1e-5,
        kf_velocity_noise: float = 1e-3,
        kf_acceleration_noise: float = 0.3,
        kf_disturbance_rate: float = 30.0,
        model_armature: float | Sequence[float] | None = None,
        model_damping: float | Sequence[float] | Literal["urdf"] | None = None,
        model_friction: float | Sequence[float] | Literal["urdf"] | None = None,
        model_delay: bool = False,
        linearize: Literal["nominal", "rti", "sqp"] = "nominal",
        sqp_tolerance: float = 1e-8,
        sqp_iterations: int = 20,
        plan_defect: Literal["exp-euler", "rk4"] = "exp-euler",
    ) -> None: ...
    def prepare(self) -> None:
        """With `linearize="rti"` or `"sqp"`: linearize and discretize the next step's stages
        along the last plan now, before its measurement, so that `step` only solves; nothing
        to do along the nominal. Releases the GIL while it works."""
    def step(self, q: ArrayLike, v: ArrayLike | None = None) -> Array:
        """Step `k` from the measured configuration `q` (`nq`) and velocity `v` (`nv`): the
        torque to apply (`nv`). Then `k` advances. When positions alone are measured
        (`measure="position"`, the default with `offset_free`) `v` may be omitted: it is
        not used; otherwise omitting it raises `recede.Error`."""
    def set_reference(self, reference: Reference, from_step: int | None = None) -> int:
        """Replace the reference from step `from_step` (default: the next step, `k`; with
        `model_delay`, `k + 1`, the torque of period `k` being sent) on: the new reference's
        `t = 0` is that step. Returns how many stages of the horizon were prepared again."""
    def push_reference(self, q: ArrayLike, v: ArrayLike | None = None, a: ArrayLike | None = None) -> None:
        """Append one sample (`nv` joint coordinates) after the last; `v`, `a` default to
        backward differences with the previous samples."""
    def reset(self) -> None:
        """Back to step 0 on the reference the tracker was built with."""

def track(robot: Robot, **scenario: Any) -> dict[str, Any]:
    """`recede track` in-process: the simulated closed loop (RK4 on the full dynamics).

    Keywords are the flags of `recede track` with `_` for `-` (`duration`, `ts`, `horizon`,
    `reference` ("sine", "minjerk", "step" or a `Reference`), `reference_csv`, `amplitude`,
    `frequency`, `offset`, `mismatch`, `payload`, `damping`, `friction`,
    `armature`, `model_armature`, `model_damping`, `model_friction`, `encoder_resolution`, `encoder_noise`, `delay`, `model_delay`, `bias`, `random_disturbance`,
    `noise`, `seed`, `solver`, `constraints`, `first_stage`, `terminal`, `w_position`,
    `w_velocity`, `w_torque`, `prefetch`, `open_loop`, `no_defect`, `substeps`,
    `limit_margin`, `torque_rate`, `qp_solver`, `qp_iterations`, `qp_time_limit`,
    `settle_time`, `offset_free`, `measure`, `kf_position_noise`, `kf_velocity_noise`,
    `kf_acceleration_noise`, `kf_disturbance_rate`; the estimator's as in `Tracker`;
    `linearize`, `sqp_tolerance`, `sqp_iterations`, `plan_defect` as in `Tracker`; `reference="step"` with
    `step_time`; `push`, one `"JOINT=N·m·s@t"` or a list of them), and
    `progress`, a callable `progress(k, steps)` called every 1 % of the
    run.

    The simulated plant: `bias` (N·m, also `disturbance=`; not both) is a constant torque
    added to the command; it, `damping`, `friction`, `armature` and the `model_*` three are
    each one number for every joint or a sequence of one per joint (`nv`, in model order),
    and the damping and friction keywords also `"urdf"` (the URDF's `<dynamics>`); `encoder_noise` (rad) is Gaussian noise on the
    measured `q` only, after `noise` and before the `encoder_resolution` rounding, drawn
    from its own stream of `seed` (0 leaves the run as it is without it); `delay=True`
    applies the torque computed at step `k` during period `k + 1` (the first command also
    drives period 0), and `u` holds the commanded torques.

    Returns `t (K,)`, `q (K, nv)`, `q_ref (K, nv)` (joint coordinates),
    `v (K, nv)`, `u (K, nv)`, `step_us (K,)` and `summary` (the keys of `summary.json`
    but its `scenario`, the flags; `summary["completed"]` says whether the run reached its
    end, `summary["stopped"]` why not, `summary["estimator"]` the estimator's errors after
    `settle_time`, or `None`).
    With an estimator (`offset_free`, or `measure="position"`) also `q_est (K, nv)` (joint
    coordinates), `v_est (K, nv)`, and with `offset_free` `d_est (K, nv)` and the true
    disturbance `d_true (K, nv)` (N·m): the columns of `track.csv`. Ctrl-C stops the run
    and raises `KeyboardInterrupt`."""

def linearize(
    robot: Robot,
    q: ArrayLike | None = None,
    v: ArrayLike | None = None,
    tau: ArrayLike | None = None,
    ts: float = 0.005,
) -> dict[str, Array]:
    """`recede linearize` at one point (`q` joint coordinates, default home; `v`, `tau`
    default 0): `M`, `C`, `g`, the continuous `Ac`, `Bc`, `c = f(x, u)`, and the ZOH
    `A`, `B`, `d` over `ts`."""

def linearize_trajectory(
    robot: Robot, reference: Reference, ts: float | None = None, substeps: int = 4
) -> dict[str, Array]:
    """The tracker's stages along `reference` (sampled every `ts`, default its own), in one
    call: `K = round(duration / ts)` stages, stage `k` from node `k` to `k + 1`, each as the
    tracker builds it (bit for bit): `A (K, nx, nx)`, `B (K, nx, nu)`, the discrete defect
    `d (K, nx)` (by `substeps` RK4 steps per period), `tau_star (K, nu)` (RNEA at the
    nodes), and the nodes `t (K,)`, `q (K, nq)`, `v (K, nv)`, `a (K, nv)`."""

def lesson(**settings: Any) -> dict[str, Any]:
    """The lesson's 1-DOF example (`recede lesson --json`): keywords `ts`, `inertia`,
    `horizon`, `q` (2 weights), `r`, `terminal`, `x0` (2), `duration`, `target`."""
