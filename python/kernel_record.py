"""Appends the medians of the recede-linalg kernel bench (criterion) to the benchmark record.

Usage: python kernel_record.py CRITERION_DIR PAIRED_TSV RECORD_FILE

Reads every `<group>/<shape>/<impl>` benchmark under CRITERION_DIR (criterion's
`target/criterion`) and pairs `recede` with `faer` per shape; reads the interleaved
timings of `benches/paired.rs` from PAIRED_TSV. Writes two Markdown sections, each with the
command, the UTC time, the commit and the machine, then the table. Standard library only.
"""

import datetime
import json
import os
import pathlib
import subprocess
import sys

GROUPS = ("gemm", "cholesky", "spd_inverse", "expm")
COMMAND = "cargo bench -p recede-linalg --bench kernels -- --warm-up-time 1 --measurement-time 3"
PAIRED = "cargo bench -p recede-linalg --bench paired"
ESTIMATOR = "cargo bench -p recede-track --bench estimator -- --warm-up-time 1 --measurement-time 3"
ESTIMATOR_GROUP = "offset-free filter, nv = 7, positions measured"
ARMATURE_GROUP = "armature estimate, nv = 7"
HEADER = f"{'kernel':<12} {'shape':<22} {'recede ns':>10} {'faer ns':>10} {'faer / recede':>14}"


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores"


def commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def medians(root: pathlib.Path) -> dict:
    """{(group, shape): {impl: median ns}} from criterion's `new/` estimates."""
    out: dict = {}
    for meta in root.glob("*/*/new/benchmark.json"):
        info = json.loads(meta.read_text())
        group, rest = info["group_id"], info["function_id"]
        if group not in GROUPS or "/" not in rest:
            continue
        shape, implementation = rest.rsplit("/", 1)
        estimates = json.loads((meta.parent / "estimates.json").read_text())
        out.setdefault((group, shape), {})[implementation] = estimates["median"]["point_estimate"]
    return out


def estimator_medians(root: pathlib.Path, group: str = None) -> dict:
    """{function: median ns} of one of the estimator bench's groups (the filter's)."""
    group = group or ESTIMATOR_GROUP
    out = {}
    for meta in root.glob("*/*/new/benchmark.json"):
        info = json.loads(meta.read_text())
        if info["group_id"] == group:
            estimates = json.loads((meta.parent / "estimates.json").read_text())
            out[info["function_id"]] = estimates["median"]["point_estimate"]
    return out


def sort_key(item):
    (group, shape), _ = item
    return (GROUPS.index(group), shape)


def row(kernel: str, shape: str, ours, theirs) -> str:
    ratio = f"{theirs / ours:.2f}" if ours and theirs else "-"
    fmt = lambda t: f"{t:.1f}" if t is not None else "-"
    return f"{kernel:<12} {shape:<22} {fmt(ours):>10} {fmt(theirs):>10} {ratio:>14}"


def section(command: str, stamp: str, notes: list, rows: list) -> list:
    return [f"## `{command}`", "", stamp, "", *notes, "", "```text", HEADER, *rows, "```", ""]


def estimator_section(root: pathlib.Path, stamp: str) -> list:
    """The estimator bench's section, or nothing when it has not run."""
    lines: list = []
    filters = estimator_medians(root)
    if filters:
        ours = filters.get("KalmanEstimator update + predict")
        dense = filters.get("nalgebra dense F P Fᵀ")
        ratio = f"{dense / ours:.2f}" if ours and dense else "-"
        lines += [
            f"## `{ESTIMATOR}`",
            "",
            stamp,
            "",
            "One measurement and one time update of the offset-free filter (21 states, 7",
            "positions measured): the block form on the workspace's kernels against the same",
            "filter in nalgebra's dense products.",
            "",
            "```text",
            f"{'implementation':<52} {'median ns':>10}",
            *[f"{name:<52} {t:>10.1f}" for name, t in sorted(filters.items())],
            f"{'dense / block form':<52} {ratio:>10}",
            "```",
            "",
        ]
        armature = estimator_medians(root, ARMATURE_GROUP)
        if armature:
            lines += [
                "One step of the armature estimate (second difference, residual torque,",
                "high-pass, Gram update, the fit's 7 × 7 inverse), in the same run:",
                "",
                "```text",
                *[f"{name:<52} {t:>10.1f}" for name, t in sorted(armature.items())],
                "```",
                "",
            ]
    return lines


def main() -> int:
    if len(sys.argv) != 4:
        print(__doc__, file=sys.stderr)
        return 2
    root, paired, record = map(pathlib.Path, sys.argv[1:])
    criterion = sorted(medians(root).items(), key=sort_key)
    if not criterion:
        print(f"no kernel benchmarks under {root}: run `{COMMAND}` first", file=sys.stderr)
        return 1
    if not paired.exists():
        print(f"no {paired}: run `{PAIRED}` first", file=sys.stderr)
        return 1
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M")
    stamp = f"{now} UTC, commit {commit()}, {machine()}"
    same_code = [
        "`recede` is the crate's kernel; outside `BLOCKED_SIZES` (30..=256) its Cholesky, and",
        "beyond n = 8 its inverse, call faer, so those rows time the same code twice.",
    ]
    lines = section(
        COMMAND,
        stamp,
        ["Medians of criterion's samples, one benchmark after the other; faer sequential", "with its scratch allocated once.", *same_code],
        [row(g, s, t.get("recede"), t.get("faer")) for (g, s), t in criterion],
    )
    paired_rows = []
    for line in paired.read_text().splitlines():
        kernel, shape, ours, theirs = line.split("\t")
        paired_rows.append(row(kernel, shape, float(ours), float(theirs)))
    lines += section(
        PAIRED,
        stamp,
        ["Interleaved rounds (ours, faer's and the input copy in rotating order, 200 rounds,", "medians, copy subtracted): robust to the machine's drift between benchmarks.", *same_code],
        paired_rows,
    )
    lines += estimator_section(root, stamp)
    with record.open("a") as out:
        out.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
