"""The LTV condensed MPC tracker written the way a Python user would: Pinocchio for the
dynamics, SciPy's expm for the zero-order hold, NumPy for the condensed problem.

It runs the same closed loop as `recede track` (same nominal, weights, defect, RK4 plant) and
times each controller step (linearize the node entering the horizon, ZOH, condensed build,
solve), so that `recede bench --peer` can report both from one machine at one time.

Reads a JSON object on stdin:
    {"urdf": path, "locked": [[name, value], ...], "ts": s, "horizon": N, "steps": K,
     "substeps": n, "q_weights": [...], "r_weights": [...],   # diagonals of Q (2nv) and R (nv)
     "q_nominal": [[...], ...], "v_nominal": [...], "tau_nominal": [...], "defects": [...],
     "x0_q": [...], "x0_v": [...], "theta_nominal": [...]}
and prints {"step_us": [...], "linearize_us", "zoh_us", "build_us", "solve_us": [...],
"theta": [[...], ...]} (the plant's joint coordinates θ*_k + q_k ⊖ q*_k before each step).
"""
import json
import sys
import time

import numpy as np
import pinocchio as pin
import scipy.linalg


def build_model(urdf, locked):
    model = pin.buildModelFromUrdf(urdf)
    if locked:
        q_ref = pin.neutral(model)
        ids = []
        for name, value in locked:
            jid = model.getJointId(name)
            joint = model.joints[jid]
            if joint.nq == 2:
                q_ref[joint.idx_q:joint.idx_q + 2] = [np.cos(value), np.sin(value)]
            else:
                q_ref[joint.idx_q] = value
            ids.append(jid)
        model = pin.buildReducedModel(model, ids, q_ref)
    return model


def rk4(model, data, q, v, tau, ts, substeps):
    h = ts / substeps
    for _ in range(substeps):
        a1 = pin.aba(model, data, q, v, tau).copy()
        v1 = v.copy()
        q2 = pin.integrate(model, q, 0.5 * h * v1)
        v2 = v + 0.5 * h * a1
        a2 = pin.aba(model, data, q2, v2, tau).copy()
        q3 = pin.integrate(model, q, 0.5 * h * v2)
        v3 = v + 0.5 * h * a2
        a3 = pin.aba(model, data, q3, v3, tau).copy()
        q4 = pin.integrate(model, q, h * v3)
        v4 = v + h * a3
        a4 = pin.aba(model, data, q4, v4, tau).copy()
        q = pin.integrate(model, q, h / 6.0 * (v1 + 2 * v2 + 2 * v3 + v4))
        v = v + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
    return q, v


def main():
    cfg = json.loads(sys.stdin.read())
    model = build_model(cfg["urdf"], cfg.get("locked", []))
    data = model.createData()
    plant_data = model.createData()
    nv = model.nv
    nx, nu = 2 * nv, nv
    ts, horizon, steps, substeps = cfg["ts"], cfg["horizon"], cfg["steps"], cfg["substeps"]
    q_nom = np.array(cfg["q_nominal"])
    v_nom = np.array(cfg["v_nominal"])
    tau_nom = np.array(cfg["tau_nominal"])
    defects = np.array(cfg["defects"])
    q_w = np.diag(cfg["q_weights"])
    r_w = np.diag(cfg["r_weights"])

    def stage(j):
        t0 = time.perf_counter()
        ddq_dq, ddq_dv, minv = pin.computeABADerivatives(model, data, q_nom[j], v_nom[j], tau_nom[j])
        minv = np.triu(minv) + np.triu(minv, 1).T
        ac = np.zeros((nx, nx))
        ac[:nv, nv:] = np.eye(nv)
        ac[nv:, :nv] = ddq_dq
        ac[nv:, nv:] = ddq_dv
        bc = np.zeros((nx, nu))
        bc[nv:, :] = minv
        t1 = time.perf_counter()
        m = np.zeros((nx + nu, nx + nu))
        m[:nx, :nx] = ac * ts
        m[:nx, nx:] = bc * ts
        e = scipy.linalg.expm(m)
        t2 = time.perf_counter()
        return (e[:nx, :nx], e[:nx, nx:], defects[j]), (t1 - t0) * 1e6, (t2 - t1) * 1e6

    window = [stage(j)[0] for j in range(horizon)]
    q_bar = scipy.linalg.block_diag(*([q_w] * horizon))  # P = Q
    r_bar = scipy.linalg.block_diag(*([r_w] * horizon))

    q = np.array(cfg["x0_q"])
    v = np.array(cfg["x0_v"])
    theta_nom = np.array(cfg["theta_nominal"])
    out = {"step_us": [], "linearize_us": [], "zoh_us": [], "build_us": [], "solve_us": [], "theta": []}
    for k in range(steps):
        out["theta"].append((theta_nom[k] + pin.difference(model, q_nom[k], q)).tolist())
        t_start = time.perf_counter()
        lin_us = zoh_us = 0.0
        if k > 0:
            new, lin_us, zoh_us = stage(k + horizon - 1)
            window = window[1:] + [new]
        t_build = time.perf_counter()
        a_bar = np.zeros((horizon * nx, nx))
        b_bar = np.zeros((horizon * nx, horizon * nu))
        d_bar = np.zeros(horizon * nx)
        phi = np.eye(nx)
        prev_d = np.zeros(nx)
        for i, (a, b, d) in enumerate(window):
            phi = a @ phi
            a_bar[i * nx:(i + 1) * nx] = phi
            if i > 0:
                b_bar[i * nx:(i + 1) * nx, :i * nu] = a @ b_bar[(i - 1) * nx:i * nx, :i * nu]
            b_bar[i * nx:(i + 1) * nx, i * nu:(i + 1) * nu] = b
            prev_d = a @ prev_d + d
            d_bar[i * nx:(i + 1) * nx] = prev_d
        h = b_bar.T @ q_bar @ b_bar + r_bar
        f = b_bar.T @ q_bar @ a_bar
        c, low = scipy.linalg.cho_factor(h)
        t_solve = time.perf_counter()
        dx = np.concatenate([pin.difference(model, q_nom[k], q), v - v_nom[k]])
        u_star = -scipy.linalg.cho_solve((c, low), f @ dx + b_bar.T @ (q_bar @ d_bar))
        u = tau_nom[k] + u_star[:nu]
        t_end = time.perf_counter()
        out["step_us"].append((t_end - t_start) * 1e6)
        out["linearize_us"].append(lin_us)
        out["zoh_us"].append(zoh_us)
        out["build_us"].append((t_solve - t_build) * 1e6)
        out["solve_us"].append((t_end - t_solve) * 1e6)
        q, v = rk4(model, plant_data, q, v, u, ts, substeps)
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
