"""Python side of the recede-pinocchio bridge (Pinocchio = PyPI package `pin`).

The Rust crate `recede-pinocchio` embeds this file and loads it into an embedded
CPython. `bootstrap` runs once per process and makes the venv's packages importable;
the other functions take NumPy arrays and make one Pinocchio call per point, one
Python call per batch:

    q    (n, nq)   configurations        v, tau, a   (n, nv)
    ddq_dq, ddq_dv, minv, M, C          (n, nv, nv)  row-major

Only the standard library is imported at module level: NumPy and Pinocchio are
imported by `bootstrap`, after the venv's site-packages is on sys.path.
"""

import importlib
import importlib.util
import os
import site
import sys

np = None
pin = None


def _venv_includes_system(venv):
    """Reads `include-system-site-packages` from the venv's pyvenv.cfg (default: false)."""
    cfg = os.path.join(venv, "pyvenv.cfg")
    try:
        with open(cfg, encoding="utf-8") as handle:
            for line in handle:
                key, sep, value = line.partition("=")
                if sep and key.strip() == "include-system-site-packages":
                    return value.strip().lower() == "true"
    except OSError:
        pass
    return False


def _site_packages(venv):
    """The venv's site-packages for the running interpreter's version, and the candidates."""
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    candidates = [
        os.path.join(venv, "lib", version, "site-packages"),
        os.path.join(venv, "Lib", "site-packages"),
    ]
    for path in candidates:
        if os.path.isdir(path):
            return path, []
    found = []
    lib = os.path.join(venv, "lib")
    if os.path.isdir(lib):
        found = sorted(
            os.path.join(lib, d, "site-packages")
            for d in os.listdir(lib)
            if os.path.isdir(os.path.join(lib, d, "site-packages"))
        )
    return None, found


def _drop_system_site_packages():
    # A venv's own interpreter does not see the base installation's site-packages
    # (nor the user site); the embedded interpreter does: remove them, and what
    # their .pth files added, so the venv alone decides what is importable.
    roots = list(site.getsitepackages())
    user = site.getusersitepackages()
    if isinstance(user, str):
        roots.append(user)
    roots = [os.path.normpath(r) for r in roots]

    def outside(path):
        p = os.path.normpath(path) if path else path
        return not any(p == r or p.startswith(r + os.sep) for r in roots)

    sys.path[:] = [p for p in sys.path if not p or outside(p)]


def bootstrap(venv):
    """Puts the venv's site-packages on sys.path (unless `venv` is None: the host
    interpreter's path is used as it is) and imports NumPy and Pinocchio.

    Returns a dict with `status` one of "ok", "no_site_packages", "missing", "wrong".
    """
    global np, pin
    result = {
        "python": "%d.%d.%d" % sys.version_info[:3],
        "venv": venv,
        "executable": sys.executable or "",
        "prefix": sys.prefix,
    }
    if venv is None:
        # Imported by the `recede` package: the host interpreter's sys.path is the caller's.
        where = sys.executable or sys.prefix
        result["site_packages"] = ""
    else:
        site_packages, found = _site_packages(venv)
        if site_packages is None:
            result.update(status="no_site_packages", found=found)
            return result
        where = site_packages
        result["site_packages"] = site_packages
        if not _venv_includes_system(venv):
            _drop_system_site_packages()
        # addsitedir (not sys.path.insert) runs the .pth files: `pin` reaches sys.path
        # through cmeel.pth -> site-packages/cmeel.prefix/lib/pythonX.Y/site-packages.
        site.addsitedir(site_packages)
        importlib.invalidate_caches()

    # Ask for pinocchio first: an empty venv lacks numpy too, but `pin` is the fix to name.
    for package, module in (("pin", "pinocchio"), ("numpy", "numpy")):
        if importlib.util.find_spec(module) is None:
            result.update(
                status="missing",
                package=package,
                detail=f"module `{module}` is not importable from {where}",
            )
            return result
    try:
        import numpy as _np
    except ImportError as exc:
        result.update(status="missing", package="numpy", detail=f"{type(exc).__name__}: {exc}")
        return result
    try:
        import pinocchio as _pin
    except ImportError as exc:
        result.update(status="missing", package="pin", detail=f"{type(exc).__name__}: {exc}")
        return result
    if not hasattr(_pin, "buildModelFromUrdf") or not hasattr(_pin, "computeABADerivatives"):
        version = getattr(_pin, "__version__", "unknown version")
        result.update(
            status="wrong",
            package="pin",
            found=f"`pinocchio` {version} at {getattr(_pin, '__file__', '?')}",
        )
        return result
    np = _np
    pin = _pin
    result.update(
        status="ok",
        pin_version=str(pin.__version__),
        numpy_version=str(np.__version__),
        pin_file=str(getattr(pin, "__file__", "")),
    )
    return result


def example_robot_data_dir(subpath):
    """Directory holding example-robot-data's robots, from the installed loader package.

    Returns (status, value): ("ok", path), ("missing", detail) or ("not_found", detail).
    """
    try:
        import example_robot_data
    except ImportError as exc:
        return "missing", f"{type(exc).__name__}: {exc}"
    try:
        return "ok", str(example_robot_data.getModelPath(subpath))
    except OSError as exc:
        return "not_found", f"{type(exc).__name__}: {exc}"


def _layout(model):
    """(name, shortname, idx_q, nq, idx_v, nv) of each joint after the universe."""
    return [
        (
            str(model.names[i]),
            str(model.joints[i].shortname()),
            int(model.joints[i].idx_q),
            int(model.joints[i].nq),
            int(model.joints[i].idx_v),
            int(model.joints[i].nv),
        )
        for i in range(1, model.njoints)
    ]


def load_urdf(path):
    """The full model of a URDF and its joint layout."""
    model = pin.buildModelFromUrdf(path)
    return model, _layout(model)


def finish_model(model, lock_ids, q_reference):
    """Locks the joints `lock_ids` at `q_reference`; returns (model, data, layout)."""
    if lock_ids:
        model = pin.buildReducedModel(model, [int(i) for i in lock_ids], q_reference)
    return model, model.createData(), _layout(model)


def with_mismatch(model, mass_scale, payload, armature=0.0):
    """A copy of `model` whose bodies have masses and rotational inertias scaled by
    `mass_scale` (centres of mass unchanged), plus a point mass `payload` at the centre of
    mass of the last body, and `armature` (rotor inertia, kg m^2: one value, or one per
    joint) added to the joints' `model.armature` (ABA and CRBA use M + diag(armature));
    returns (model, data)."""
    changed = pin.Model(model)
    armature = np.broadcast_to(np.asarray(armature, dtype=float), (model.nv,))
    if np.any(armature > 0.0):
        changed.armature = np.asarray(model.armature, dtype=float) + armature
    for i in range(1, changed.njoints):
        body = changed.inertias[i]
        changed.inertias[i] = pin.Inertia(body.mass * mass_scale, body.lever, body.inertia * mass_scale)
    if payload > 0.0:
        last = changed.njoints - 1
        point = pin.Inertia(payload, changed.inertias[last].lever.copy(), np.zeros((3, 3)))
        changed.inertias[last] = changed.inertias[last] + point
    return changed, changed.createData()


def linearize_batch(model, data, q, v, tau):
    """ABA derivatives at n points: (n, nv, nv) x 3 and (n, nv)."""
    n, nv = q.shape[0], model.nv
    ddq_dq = np.empty((n, nv, nv))
    ddq_dv = np.empty((n, nv, nv))
    minv = np.empty((n, nv, nv))
    ddq = np.empty((n, nv))
    aba_derivatives = pin.computeABADerivatives
    for k in range(n):
        # The returned tuple is (ddq_dq, ddq_dv, Minv): cheaper than three attribute reads.
        ddq_dq[k], ddq_dv[k], minv[k] = aba_derivatives(model, data, q[k], v[k], tau[k])
        ddq[k] = data.ddq
    return ddq_dq, ddq_dv, minv, ddq


def rnea_batch(model, data, q, v, a):
    """tau = RNEA(q, v, a) at n points: (n, nv)."""
    out = np.empty((q.shape[0], model.nv))
    rnea = pin.rnea
    for k in range(q.shape[0]):
        out[k] = rnea(model, data, q[k], v[k], a[k])
    return out


def aba_batch(model, data, q, v, tau):
    """ddq = ABA(q, v, tau) at n points: (n, nv)."""
    out = np.empty((q.shape[0], model.nv))
    aba = pin.aba
    for k in range(q.shape[0]):
        out[k] = aba(model, data, q[k], v[k], tau[k])
    return out


def crba_batch(model, data, q):
    """M(q) at n points (upper triangle guaranteed): (n, nv, nv)."""
    out = np.empty((q.shape[0], model.nv, model.nv))
    crba = pin.crba
    for k in range(q.shape[0]):
        out[k] = crba(model, data, q[k])
    return out


def coriolis_batch(model, data, q, v):
    """C(q, v) at n points: (n, nv, nv)."""
    out = np.empty((q.shape[0], model.nv, model.nv))
    coriolis = pin.computeCoriolisMatrix
    for k in range(q.shape[0]):
        out[k] = coriolis(model, data, q[k], v[k])
    return out


def gravity_batch(model, data, q):
    """g(q) at n points: (n, nv)."""
    out = np.empty((q.shape[0], model.nv))
    gravity = pin.computeGeneralizedGravity
    for k in range(q.shape[0]):
        out[k] = gravity(model, data, q[k])
    return out


def integrate_batch(model, q, dq):
    """pin.integrate at n points: (n, nq)."""
    out = np.empty((q.shape[0], model.nq))
    for k in range(q.shape[0]):
        out[k] = pin.integrate(model, q[k], dq[k])
    return out


def difference_batch(model, q0, q1):
    """pin.difference at n points: (n, nv)."""
    out = np.empty((q0.shape[0], model.nv))
    for k in range(q0.shape[0]):
        out[k] = pin.difference(model, q0[k], q1[k])
    return out


def neutral(model):
    """pin.neutral: (nq,)."""
    return np.array(pin.neutral(model), dtype=float)
