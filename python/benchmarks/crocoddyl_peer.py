"""Crocoddyl's DDP as the peer of recede's tracking step: FDDP and BoxFDDP (the torque box)
on the same arm, period, horizon, weights and reference, one iteration per step,
warm-started with the previous solution shifted by one node, in the same closed loop.

Runs in its own venv (`make crocoddyl-venv`, python/requirements-crocoddyl.txt): Crocoddyl
3.2.1 with `pin` 4.0.0. With `pin` 4.1.0, Crocoddyl 3.2.1's
`DifferentialActionModelFreeFwdDynamics` leaves gravity out (at τ = RNEA it returns M⁻¹g
instead of 0); the check below refuses such a pair.

The problem, node i = 0 … N−1 of the horizon at step k (node k + i of the nominal):
    running   dt·l_i,  l_i = (x_i − x*_{k+i})ᵀ (Q/dt) (x_i − x*_{k+i}) + (u_i − τ*_{k+i})ᵀ (R/dt) (u_i − τ*_{k+i})
    terminal  (x_N − x*_{k+N})ᵀ Q (x_N − x*_{k+N})
    dynamics  x_{i+1} = the integrator's step of ABA over dt: "euler" (the default,
              IntegratedActionModelEuler, Crocoddyl's semi-implicit Euler) or "rk4"
              (IntegratedActionModelRK, the cost at the node only)
so the cost is recede's Σ δxᵀQδx + δuᵀRδu on x_1 … x_N and u_0 … u_{N−1} (the activation
weights are 2Q/dt, 2R/dt and 2Q: Crocoddyl's activation is ½‖r‖²_w and it scales a running
cost by dt). Differences from recede: Crocoddyl steps each node with one Euler (or RK4)
step of dt where recede takes the exact ZOH of the linearization with the RK4 defect of
`substeps` steps (Euler is the cheaper model: the ratio of step times is in the peer's
favour); the position and velocity limits are not in BoxFDDP's problem (it bounds u only).

Reads on stdin the JSON object of `ltv_mpc_peer.py` plus "effort": [...], "solvers":
["fddp", "boxfddp"] and "integrator"; prints {"<solver>": {"step_us": [...],
"theta": [[...], ...], "u": [[...], ...]}, "versions": {...}} with θ*_k + q_k ⊖ q*_k of the
plant (RK4 of `substeps` steps, as recede's) before each step.

With "converge": {"iterations": n, "tolerance": t} it solves the first step's problem with
FDDP to convergence instead (from the nominal, at most n iterations, Crocoddyl's stopping
criterion below t), on nodes that are recede's (`SameNode`: one RK4 step per period,
whose derivatives Crocoddyl computes, and the cost at the nodes: Crocoddyl's own RK4 node
integrates the running cost over the period instead), and prints {"converged": {"xs":
[...], "us": [...], "iterations": ..., "stop": ..., "cost": ..., "converged": bool},
"versions": {...}}: the reference for recede's SQP.
"""
import json
import sys
import time

import numpy as np
import pinocchio as pin

import crocoddyl

sys.path.insert(0, __file__.rsplit("/", 2)[0] + "/baselines")
from ltv_mpc_peer import build_model, rk4  # noqa: E402


def check_gravity(model):
    """At τ = RNEA(q, 0, 0) Crocoddyl's free dynamics must return q̈ = 0."""
    state = crocoddyl.StateMultibody(model)
    costs = crocoddyl.CostModelSum(state, model.nv)
    dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(
        state, crocoddyl.ActuationModelFull(state), costs
    )
    data = dam.createData()
    q = pin.neutral(model)
    tau = pin.rnea(model, model.createData(), q, np.zeros(model.nv), np.zeros(model.nv))
    dam.calc(data, np.concatenate([q, np.zeros(model.nv)]), tau)
    if np.abs(data.xout).max() > 1e-8:
        raise SystemExit(
            f"Crocoddyl {crocoddyl.__version__} with pin {pin.__version__} drops gravity "
            f"(q̈ = {np.abs(data.xout).max():.3g} at τ = RNEA): use the pinned peer venv "
            "(make crocoddyl-venv)"
        )


def node_model(state, nv, dt, q_weights, r_weights, x_ref, u_ref, terminal, effort, integrator):
    costs = crocoddyl.CostModelSum(state, nv)
    scale = 1.0 if terminal else 1.0 / dt
    x_cost = crocoddyl.CostModelResidual(
        state,
        crocoddyl.ActivationModelWeightedQuad(2.0 * scale * q_weights),
        crocoddyl.ResidualModelState(state, x_ref, nv),
    )
    costs.addCost("state", x_cost, 1.0)
    if not terminal:
        u_cost = crocoddyl.CostModelResidual(
            state,
            crocoddyl.ActivationModelWeightedQuad(2.0 * scale * r_weights),
            crocoddyl.ResidualModelControl(state, u_ref),
        )
        costs.addCost("torque", u_cost, 1.0)
    dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(
        state, crocoddyl.ActuationModelFull(state), costs
    )
    if terminal:
        return crocoddyl.IntegratedActionModelEuler(dam, 0.0)
    if integrator == "rk4":
        model = crocoddyl.IntegratedActionModelRK(dam, crocoddyl.RKType.four, dt, False)
    else:
        model = crocoddyl.IntegratedActionModelEuler(dam, dt)
    model.u_lb = -effort
    model.u_ub = effort
    return model


def set_references(problem, xs_ref, us_ref, k, n):
    for i, m in enumerate(problem.runningModels):
        costs = m.differential.costs.costs
        costs["state"].cost.residual.reference = xs_ref[k + i]
        costs["torque"].cost.residual.reference = us_ref[k + i]
    problem.terminalModel.differential.costs.costs["state"].cost.residual.reference = xs_ref[k + n]


def run(cfg, which):
    model = build_model(cfg["urdf"], cfg["locked"])
    data = model.createData()
    nv, ts, n, steps = model.nv, cfg["ts"], cfg["horizon"], cfg["steps"]
    state = crocoddyl.StateMultibody(model)
    qn = [np.array(q) for q in cfg["q_nominal"]]
    vn = [np.array(v) for v in cfg["v_nominal"]]
    tau = [np.array(t) for t in cfg["tau_nominal"]]
    theta_n = [np.array(t) for t in cfg["theta_nominal"]]
    xs_ref = [np.concatenate([q, v]) for q, v in zip(qn, vn)]
    us_ref = tau + [tau[-1]] * (n + 1)
    xs_ref = xs_ref + [xs_ref[-1]] * (n + 1)
    q_weights = np.array(cfg["q_weights"], dtype=float)
    r_weights = np.array(cfg["r_weights"], dtype=float)
    effort = np.array(cfg["effort"], dtype=float)
    integrator = cfg.get("integrator", "euler")
    running = [
        node_model(state, nv, ts, q_weights, r_weights, xs_ref[i], us_ref[i], False, effort, integrator)
        for i in range(n)
    ]
    terminal = node_model(
        state, nv, ts, q_weights, r_weights, xs_ref[n], None, True, effort, integrator
    )
    q, v = np.array(cfg["x0_q"]), np.array(cfg["x0_v"])
    problem = crocoddyl.ShootingProblem(np.concatenate([q, v]), running, terminal)
    solver = crocoddyl.SolverBoxFDDP(problem) if which == "boxfddp" else crocoddyl.SolverFDDP(problem)
    xs = [xs_ref[i].copy() for i in range(n + 1)]
    us = [us_ref[i].copy() for i in range(n)]
    step_us, theta, applied = [], [], []
    for k in range(steps):
        theta.append((theta_n[k] + pin.difference(model, qn[k], q)).tolist())
        x = np.concatenate([q, v])
        start = time.perf_counter()
        # The step: move the window, warm start from the shifted solution, one iteration.
        problem.x0 = x
        set_references(problem, xs_ref, us_ref, k, n)
        xs[0] = x
        solver.solve(xs, us, 1, False)
        u = solver.us[0].copy()
        step_us.append((time.perf_counter() - start) * 1e6)
        xs = list(solver.xs[1:]) + [solver.xs[-1]]
        us = list(solver.us[1:]) + [solver.us[-1]]
        applied.append(u.tolist())
        q, v = rk4(model, data, q, v, u, ts, cfg["substeps"])
    return {"step_us": step_us, "theta": theta, "u": applied}


class SameNode(crocoddyl.ActionModelAbstract):
    """recede's node exactly: the dynamics of `inner` (an RK4 node without cost, whose
    derivatives Crocoddyl computes), the cost (x − x*)ᵀQ(x − x*) + (u − τ*)ᵀR(u − τ*) at the
    node itself (no quadrature over the period), the state term left out at node 0 (x_0 is
    fixed) and alone at the terminal node."""

    def __init__(self, state, nu, inner, x_ref, u_ref, q_weights, r_weights, with_state):
        crocoddyl.ActionModelAbstract.__init__(self, state, nu, 0)
        self.inner = inner
        self.inner_data = inner.createData() if inner is not None else None
        self.x_ref, self.u_ref = x_ref, u_ref
        self.q = q_weights if with_state else np.zeros_like(q_weights)
        self.r = r_weights

    def calc(self, data, x, u=None):
        dx = self.state.diff(self.x_ref, x)
        data.cost = float(dx @ (self.q * dx))
        if self.inner is None or u is None:
            data.xnext[:] = x
            return
        self.inner.calc(self.inner_data, x, u)
        data.xnext[:] = self.inner_data.xnext
        du = u - self.u_ref
        data.cost += float(du @ (self.r * du))

    def calcDiff(self, data, x, u=None):
        dx = self.state.diff(self.x_ref, x)
        data.Lx[:] = 2.0 * self.q * dx
        data.Lxx[:, :] = np.diag(2.0 * self.q)
        if self.inner is None or u is None:
            return
        self.inner.calcDiff(self.inner_data, x, u)
        data.Fx[:, :] = self.inner_data.Fx
        data.Fu[:, :] = self.inner_data.Fu
        du = u - self.u_ref
        data.Lu[:] = 2.0 * self.r * du
        data.Luu[:, :] = np.diag(2.0 * self.r)


def converge(cfg):
    """The first step's problem (no torque box: FDDP) solved to convergence, on nodes that
    are recede's: one RK4 step of ABA per period, the cost at the nodes."""
    model = build_model(cfg["urdf"], cfg["locked"])
    nv, ts, n = model.nv, cfg["ts"], cfg["horizon"]
    state = crocoddyl.StateMultibody(model)
    xs_ref = [np.concatenate([np.array(q), np.array(v)]) for q, v in zip(cfg["q_nominal"], cfg["v_nominal"])]
    us_ref = [np.array(t) for t in cfg["tau_nominal"]]
    q_weights = np.array(cfg["q_weights"], dtype=float)
    r_weights = np.array(cfg["r_weights"], dtype=float)

    def dynamics():
        free = crocoddyl.DifferentialActionModelFreeFwdDynamics(
            state, crocoddyl.ActuationModelFull(state), crocoddyl.CostModelSum(state, nv)
        )
        return crocoddyl.IntegratedActionModelRK(free, crocoddyl.RKType.four, ts, False)

    running = [
        SameNode(state, nv, dynamics(), xs_ref[i], us_ref[i], q_weights, r_weights, i > 0)
        for i in range(n)
    ]
    terminal = SameNode(state, nv, None, xs_ref[n], None, q_weights, r_weights, True)
    x0 = np.concatenate([np.array(cfg["x0_q"]), np.array(cfg["x0_v"])])
    problem = crocoddyl.ShootingProblem(x0, running, terminal)
    solver = crocoddyl.SolverFDDP(problem)
    solver.th_stop = cfg["converge"]["tolerance"]
    xs = [x0] + [xs_ref[i].copy() for i in range(1, n + 1)]
    us = [us_ref[i].copy() for i in range(n)]
    converged = solver.solve(xs, us, cfg["converge"]["iterations"], False)
    return {
        "xs": [x.tolist() for x in solver.xs],
        "us": [u.tolist() for u in solver.us],
        "iterations": solver.iter,
        "stop": solver.stop,
        "cost": solver.cost,
        "converged": bool(converged),
    }


def main():
    cfg = json.load(sys.stdin)
    check_gravity(build_model(cfg["urdf"], cfg["locked"]))
    if "converge" in cfg:
        out = {"converged": converge(cfg)}
    else:
        out = {s: run(cfg, s) for s in cfg.get("solvers", ["fddp", "boxfddp"])}
    out["versions"] = {
        "crocoddyl": crocoddyl.__version__,
        "pin": pin.__version__,
        "integrator": cfg.get("integrator", "euler"),
    }
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
