"""Appends the medians of the recede-linalg kernel bench (criterion) to the benchmark record.

Usage: python kernel_record.py CRITERION_DIR RECORD_FILE

Reads every `<group>/<shape>/<impl>` benchmark under CRITERION_DIR (criterion's
`target/criterion`), pairs `recede` with `faer` per shape and writes one Markdown section:
the command, the UTC time, the commit and the machine, then the table. Standard library only.
"""

import datetime
import json
import os
import pathlib
import subprocess
import sys

GROUPS = ("gemm", "cholesky", "spd_inverse", "expm")
COMMAND = "cargo bench -p recede-linalg --bench kernels -- --warm-up-time 1 --measurement-time 3"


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


def sort_key(item):
    (group, shape), _ = item
    return (GROUPS.index(group), shape)


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    root, record = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
    rows = sorted(medians(root).items(), key=sort_key)
    if not rows:
        print(f"no kernel benchmarks under {root}: run `{COMMAND}` first", file=sys.stderr)
        return 1
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M")
    lines = [
        f"## `{COMMAND}`",
        "",
        f"{now} UTC, commit {commit()}, {machine()}",
        "",
        "Medians of criterion's samples; faer sequential with its scratch allocated once.",
        "`recede` is the crate's kernel (for the general Cholesky and inverse beyond n = 8 it",
        "calls faer, so those rows measure the same code twice).",
        "",
        "```text",
        f"{'kernel':<12} {'shape':<22} {'recede ns':>10} {'faer ns':>10} {'faer / recede':>14}",
    ]
    for (group, shape), times in rows:
        ours, theirs = times.get("recede"), times.get("faer")
        ratio = f"{theirs / ours:.2f}" if ours and theirs else "-"
        fmt = lambda t: f"{t:.1f}" if t is not None else "-"
        lines.append(f"{group:<12} {shape:<22} {fmt(ours):>10} {fmt(theirs):>10} {ratio:>14}")
    lines += ["```", ""]
    with record.open("a") as out:
        out.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
