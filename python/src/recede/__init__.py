"""recede: receding-horizon (model predictive) control of robot arms, from Python.

The Rust core in your interpreter: NumPy float64 arrays in and out, Pinocchio and
example-robot-data from this environment.

>>> import recede
>>> panda = recede.Robot("panda")
>>> tracker = recede.Tracker(panda, recede.Reference.sine(panda), ts=0.005, horizon=20)
>>> tau = tracker.step(q, v)   # your measurement in, the torque to apply out

`Robot` loads a registry robot or any URDF; `Reference` holds a joint reference (samples,
sine, minimum jerk); `Tracker` is the LTV MPC tracker of `recede track`, stepped by your loop;
`track` runs `recede track` in-process; `sweep` runs the scenarios of a `recede sweep` file
here or as Ray tasks; `linearize` and `linearize_trajectory` give the
dynamics' linearization and its ZOH at a point and along a reference; `lesson` is the 1-DOF
example of `recede lesson`. Every error is a `recede.Error` (a `ValueError`).
"""

from ._recede import (
    Error,
    Reference,
    Robot,
    Tracker,
    __version__,
    lesson,
    linearize,
    linearize_trajectory,
    robots,
    track,
)
from .sweep import sweep

__all__ = [
    "Error",
    "Reference",
    "Robot",
    "Tracker",
    "__version__",
    "lesson",
    "linearize",
    "linearize_trajectory",
    "robots",
    "sweep",
    "track",
]
