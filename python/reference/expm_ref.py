"""Reference matrix exponentials from SciPy for the recede-zoh integration test.

Reads JSON from stdin: {"matrices": [M1, M2, ...]}, each M a list of rows.
Writes JSON to stdout: {"expm": [expm(M1), expm(M2), ...]}, same layout,
computed with scipy.linalg.expm in float64. Floats are written with repr
(shortest round-trip form), so no digits are lost.
"""

import json
import sys

import numpy as np
import scipy
import scipy.linalg


def main() -> int:
    request = json.load(sys.stdin)
    out = []
    for m in request["matrices"]:
        a = np.array(m, dtype=np.float64)
        if a.ndim != 2 or a.shape[0] != a.shape[1]:
            print(f"expm_ref.py: matrix of shape {a.shape} is not square", file=sys.stderr)
            return 2
        # tolist() yields Python floats; no float() on arrays (rejected by NumPy >= 2.x).
        out.append(scipy.linalg.expm(a).tolist())
    json.dump(
        {"expm": out, "scipy": scipy.__version__, "numpy": np.__version__},
        sys.stdout,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
