"""The lesson's receding-horizon controller for the 1-DOF joint, in NumPy.

An independent implementation of Chapter 10, Lesson 1, §8.1 (prediction matrices by matrix
powers, condensed H and F, U* = -H^{-1} F x, first move, plant x+ = A x + B u), used by the
Rust tests as a reference. The listing's `float(x[0])` on one-element arrays is rejected by
current NumPy; `.item()` is used instead.

Reads a JSON object of settings on stdin (all optional):
    {"ts": 0.02, "inertia": 1.0, "q": [10, 1], "r": 0.1, "horizon": 20,
     "x0": [0.5, 0.0], "steps": 50, "terminal": "q" | "dare"}
and prints {"A", "B", "K_N", "P", "P_dare", "K_inf", "trajectory": [[t, q, qdot, u], ...],
"lyapunov_margins"} as JSON. K_inf is the LQR gain from SciPy's DARE; lyapunov_margins[k] is
V_N(x_{k+1}) - V_N(x_k) + x_k'Q x_k + u_k'R u_k along the closed loop (lesson, section 6), with
V_N(x) = x'Q x + x'A_bar'Q_bar A_bar x - (F x)'H^{-1}(F x), the minimum of J_N over U.
"""
import json
import sys

import numpy as np
import scipy.linalg


def lesson(settings):
    ts = float(settings.get("ts", 0.02))
    inertia = float(settings.get("inertia", 1.0))
    n_horizon = int(settings.get("horizon", 20))
    steps = int(settings.get("steps", 50))

    a = np.array([[1.0, ts], [0.0, 1.0]])
    b = np.array([[0.5 * ts**2 / inertia], [ts / inertia]])
    q = np.diag(np.asarray(settings.get("q", [10.0, 1.0]), dtype=float))
    r = np.array([[float(settings.get("r", 0.1))]])
    p_dare = scipy.linalg.solve_discrete_are(a, b, q, r)
    k_inf = -np.linalg.solve(r + b.T @ p_dare @ b, b.T @ p_dare @ a)
    if settings.get("terminal", "q") == "dare":
        p = p_dare
    else:
        p = q.copy()
    n = a.shape[0]
    m = b.shape[1]

    a_bar = np.zeros((n_horizon * n, n))
    b_bar = np.zeros((n_horizon * n, n_horizon * m))
    for i in range(n_horizon):
        a_bar[i * n:(i + 1) * n, :] = np.linalg.matrix_power(a, i + 1)
        for j in range(i + 1):
            b_bar[i * n:(i + 1) * n, j * m:(j + 1) * m] = np.linalg.matrix_power(a, i - j) @ b

    q_bar = np.kron(np.eye(n_horizon - 1), q)
    q_bar = np.block([
        [q_bar, np.zeros(((n_horizon - 1) * n, n))],
        [np.zeros((n, (n_horizon - 1) * n)), p],
    ])
    r_bar = np.kron(np.eye(n_horizon), r)
    h = b_bar.T @ q_bar @ b_bar + r_bar
    f = b_bar.T @ q_bar @ a_bar
    h_inv = np.linalg.inv(h)
    k_n = -(h_inv @ f)[:m, :]

    def value(x):
        fx = f @ x
        return (x.T @ q @ x + (a_bar @ x).T @ q_bar @ (a_bar @ x) - fx.T @ h_inv @ fx).item()

    x = np.asarray(settings.get("x0", [0.5, 0.0]), dtype=float).reshape(n, 1)
    trajectory = []
    margins = []
    for k in range(steps):
        u_star = -h_inv @ (f @ x)
        u = u_star[0].item()
        trajectory.append([k * ts, x[0].item(), x[1].item(), u])
        x_next = a @ x + b * u
        stage = (x.T @ q @ x).item() + r.item() * u * u
        margins.append(value(x_next) - value(x) + stage)
        x = x_next
    return {
        "A": a.tolist(),
        "B": b.tolist(),
        "K_N": k_n.tolist(),
        "P": p.tolist(),
        "P_dare": p_dare.tolist(),
        "K_inf": k_inf.tolist(),
        "trajectory": trajectory,
        "lyapunov_margins": margins,
    }


if __name__ == "__main__":
    text = sys.stdin.read().strip()
    json.dump(lesson(json.loads(text) if text else {}), sys.stdout)
    sys.stdout.write("\n")
