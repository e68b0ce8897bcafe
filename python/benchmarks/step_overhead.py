"""What the Python layer adds to one `recede.Tracker.step`.

Times each `tracker.step(q, v)` call from Python (`time.perf_counter_ns`, around the call
alone) and reads, in the same iteration, the Rust step's own time `tracker.stats["step_us"]`;
the difference is what the binding costs per step: argument conversion, the GIL release and
reacquisition, the returned array. Setting: `Robot("panda")`, `constraints="none"` (no QP;
the condensed solver, or `--solver riccati`), Ts = 1 ms, N = 20, the default sine reference;
the plant is the nominal state plus Gaussian noise (1e-4 rad, 1e-3 rad/s), so every step does
the work of a closed loop without a simulator's cost in the loop. The first `--warmup` steps
are run but not counted.

Run (from the repository root, in the venv with the `recede` wheel installed):

    python python/benchmarks/step_overhead.py
    python python/benchmarks/step_overhead.py --solver riccati
    python python/benchmarks/step_overhead.py --steps 3000 --record docs/benchmarks.md

Prints medians and p90 of the call time, the Rust step time and their per-step difference.
`--record FILE` appends the same figures as a Markdown section (command, UTC time, commit,
machine, load average, table). A benchmark, not a test: the exit code says only whether it ran.
"""

from __future__ import annotations

import argparse
import datetime
import os
import pathlib
import platform
import shlex
import subprocess
import sys
import time

import numpy as np

try:
    import recede
except ImportError:
    print("recede is not installed: pip install the recede wheel (maturin build)", file=sys.stderr)
    sys.exit(2)

TS = 0.001
HORIZON = 20


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores"


def load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


def commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def measure(steps: int, warmup: int, seed: int, solver: str | None) -> dict[str, np.ndarray]:
    """Per counted step: `call_us` (Python), `step_us` (Rust), `overhead_us` (the difference)."""
    robot = recede.Robot("panda")
    total = steps + warmup
    reference = recede.Reference.sine(robot, duration=total * TS, ts=TS)
    tracker = recede.Tracker(
        robot, reference, ts=TS, horizon=HORIZON, constraints="none", solver=solver
    )
    if tracker.steps < total:
        raise SystemExit(f"the reference covers {tracker.steps} steps, {total} needed")
    nominal = reference.sample(robot, ts=TS, nodes=total)
    rng = np.random.default_rng(seed)
    q_all = nominal["q"] + rng.normal(0.0, 1e-4, nominal["q"].shape)
    v_all = nominal["v"] + rng.normal(0.0, 1e-3, nominal["v"].shape)
    call = np.empty(total)
    rust = np.empty(total)
    clock = time.perf_counter_ns
    step = tracker.step
    for k in range(total):
        q = q_all[k]
        v = v_all[k]
        t0 = clock()
        step(q, v)
        t1 = clock()
        call[k] = (t1 - t0) * 1e-3
        rust[k] = tracker.stats["step_us"]
    call, rust = call[warmup:], rust[warmup:]
    return {"call_us": call, "step_us": rust, "overhead_us": call - rust}


def table(figures: dict[str, np.ndarray]) -> list[str]:
    rows = [
        ("`tracker.step` call (Python)", figures["call_us"]),
        ('Rust step (`stats["step_us"]`)', figures["step_us"]),
        ("overhead (call − Rust, per step)", figures["overhead_us"]),
    ]
    lines = ["| µs | median | p90 | p99 |", "|---|---:|---:|---:|"]
    for name, x in rows:
        p50, p90, p99 = np.percentile(x, [50, 90, 99])
        lines.append(f"| {name} | {p50:.1f} | {p90:.1f} | {p99:.1f} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=3000, help="counted steps, default 3000")
    parser.add_argument("--warmup", type=int, default=100, help="uncounted first steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--solver",
        choices=("condensed", "riccati"),
        help="the tracker's solver (default condensed)",
    )
    parser.add_argument("--record", type=pathlib.Path, help="append a Markdown section here")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.warmup < 0:
        parser.error("--steps must be positive and --warmup not negative")

    figures = measure(args.steps, args.warmup, args.seed, args.solver)
    overhead = figures["overhead_us"]
    head = (
        f"panda, constraints none, {args.solver or 'condensed'}, Ts = {TS} s, N = {HORIZON}: "
        f"{args.steps} steps "
        f"(after {args.warmup} warm-up), recede {recede.__version__}, "
        f"Python {platform.python_version()}"
    )
    lines = table(figures)
    print(head)
    print("\n".join(lines))
    print(
        f"overhead: median {np.median(overhead):.1f} µs, p90 {np.percentile(overhead, 90):.1f} µs"
        f" ({100 * np.median(overhead) / np.median(figures['call_us']):.0f} % of the median call)"
    )
    if args.record:
        command = "python python/benchmarks/step_overhead.py " + shlex.join(
            a for a in (argv if argv is not None else sys.argv[1:])
        )
        now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
        section = [
            "",
            f"## `{command.strip()}`",
            "",
            f"{now}, commit {commit()}, {machine()}, load average {load()}",
            "",
            head,
            "",
            *lines,
            "",
        ]
        with args.record.open("a", encoding="utf-8") as handle:
            handle.write("\n".join(section))
        print(f"recorded: {args.record}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
