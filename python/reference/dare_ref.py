"""Reference DARE solutions from SciPy for the recede-mpc integration test.

Reads a JSON list of {"A", "B", "Q", "R"} (row-major nested lists) on stdin and prints a
JSON list of {"P", "K"} with P = scipy.linalg.solve_discrete_are(A, B, Q, R) and
K = -(R + BᵀPB)⁻¹ BᵀPA (so that u = K x), in the same order.
"""

import json
import sys

import numpy as np
import scipy.linalg


def solve(case):
    a = np.asarray(case["A"], dtype=float)
    b = np.asarray(case["B"], dtype=float)
    q = np.asarray(case["Q"], dtype=float)
    r = np.asarray(case["R"], dtype=float)
    p = scipy.linalg.solve_discrete_are(a, b, q, r)
    k = -np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    # tolist() yields Python floats; json writes them with round-trip precision.
    return {"P": p.tolist(), "K": k.tolist()}


def main():
    cases = json.load(sys.stdin)
    json.dump([solve(c) for c in cases], sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
