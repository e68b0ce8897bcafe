"""Sweeps: closed loops over a grid or a random design of `recede track` settings, the
scenarios of a sweep file run here or as Ray tasks, into the table `recede sweep` writes.

>>> rows = recede.sweep("payload.toml", out="runs/payload")                  # this process
>>> rows = recede.sweep("payload.toml", out="runs/payload", backend="ray")   # Ray tasks

The file is `recede sweep`'s (`[scenario]` the base scenario, `[sweep]` the axes, `samples`,
`seed`); scenario `i` is the same everywhere, and so is each row: the scenarios run in the
Rust core, the table is written by it (sweep.csv, sweep.parquet, robustness.png, and
trajectories.parquet with `trajectories=True`).
"""

import json
from pathlib import Path

from . import _recede
from ._recede import Error

BACKENDS = ("local", "ray")


def _read(config):
    path = Path(config)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise Error(f"cannot read sweep file {config}: {error}") from None
    return text, str(path.resolve().parent), f"sweep file {config}"


def _run_chunk(text, directory, name, indices, trajectories):
    """One Ray task: scenarios `indices`, their outcomes as JSON (the task imports recede)."""
    from recede import _recede as core

    return core._sweep_run(text, directory, name, list(indices), trajectories)


def _on_ray(text, directory, name, count, trajectories, chunk, address):
    try:
        import ray
    except ImportError:
        raise Error(
            "backend='ray' needs Ray in this environment: pip install 'recede[ray]' "
            "(or `make venv`, which pins it)"
        ) from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        size = chunk or max(1, -(-count // (4 * cpus)))
        task = ray.remote(_run_chunk)
        parts = [
            (start, task.remote(text, directory, name, range(start, min(start + size, count)),
                                trajectories))
            for start in range(0, count, size)
        ]
        outcomes = []
        for start, ref in parts:
            try:
                outcomes.extend(json.loads(ray.get(ref)))
            except ray.exceptions.RayError as failure:
                # A task lost with its worker: its scenarios are rows that say so.
                stop = min(start + size, count)
                message = f"the Ray task of scenarios {start}..{stop - 1} failed: {failure}"
                outcomes.extend(_failed(message) for _ in range(start, stop))
        return outcomes
    finally:
        if started_here:
            ray.shutdown()


def _failed(message):
    """The outcome of a scenario that did not run: the core fills in the missing figures."""
    return {"status": "error", "message": message.splitlines()[0] if message else ""}


def sweep(
    config: "str | Path",
    out: "str | Path",
    backend: str = "local",
    trajectories: bool = False,
    chunk: "int | None" = None,
    address: "str | None" = None,
) -> "list[dict]":
    """Runs every scenario of the sweep file `config` and writes the table into `out` (a
    directory, created): sweep.csv, sweep.parquet and robustness.png, as `recede sweep`.

    `backend`: `"local"` runs the scenarios one after the other in this process; `"ray"`
    as Ray tasks of `chunk` scenarios each (default: about four tasks per CPU of the
    cluster), on the Ray instance this process is connected to, else one `ray.init(address)`
    starts or joins (`address=None`: a local instance, shut down again after the sweep).
    `trajectories=True` adds trajectories.parquet (every step of every scenario).

    Returns one dict per scenario, in order: `index`, the swept values, and the figures
    (`status` `ok` / `stopped` / `error`, `message`, `steps`, `max_error_rad`,
    `rms_error_rad`, `max_torque_ratio`, `limits_violated`, `violations`, `fallbacks`,
    `constraint_active_steps`, `step_us_median`, `step_us_p99`, `step_us_max`; None where a
    run has no such figure). A scenario that fails is a row with its error, never a lost
    sweep."""
    if backend not in BACKENDS:
        raise Error(f"backend: {backend!r} is none of {', '.join(map(repr, BACKENDS))}")
    if chunk is not None and (not isinstance(chunk, int) or chunk < 1):
        raise Error(f"chunk: {chunk!r} is not a number of scenarios (an int >= 1)")
    text, directory, name = _read(config)
    count = _recede._sweep_size(text, directory, name)
    if backend == "local":
        outcomes = json.loads(_recede._sweep_run(text, directory, name, list(range(count)),
                                                trajectories))
    else:
        outcomes = _on_ray(text, directory, name, count, trajectories, chunk, address)
    written = json.loads(_recede._sweep_write(text, directory, name, json.dumps(outcomes),
                                              str(out)))
    parameters = json.loads(_recede._sweep_parameters(text, directory, name))
    return [
        {"index": index, **swept, **outcome}
        for index, (swept, outcome) in enumerate(zip(parameters, written))
    ]
