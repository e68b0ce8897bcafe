"""`recede.sweep`: the scenarios of a `recede sweep` file in this process and as Ray tasks
give the table `recede sweep` writes, bit for bit but for the step times; pyarrow reads its
Parquet files; errors and failed scenarios."""

import csv
import os

# Ray on loopback only, before it is imported: its servers bind 127.0.0.1 (by default they
# bind every interface and find the node's address through a public one), and its dashboard
# agent's cloud-metadata probes go to a closed local port instead of 169.254.169.254.
os.environ.update(
    RAY_USAGE_STATS_ENABLED="0",
    RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",
    http_proxy="http://127.0.0.1:9",
    https_proxy="http://127.0.0.1:9",
    no_proxy="127.0.0.1,localhost",
)

import pyarrow.parquet as pq  # noqa: E402
import pytest  # noqa: E402
import ray  # noqa: E402

import recede

SWEEP = """\
[scenario]
robot = "planar_2link"
duration = 0.6
settle-time = 0.3
[sweep]
payload = [0, 0.5]
mismatch = { uniform = [0.8, 1.2] }
samples = 4
seed = 3
"""


def table(directory):
    """sweep.csv without its wall-clock columns."""
    with open(directory / "sweep.csv", newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    keep = [i for i, name in enumerate(rows[0]) if not name.startswith("step_us")]
    return [[row[i] for i in keep] for row in rows]


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep") / "sweep.toml"
    path.write_text(SWEEP)
    return path


@pytest.fixture(scope="module")
def cli_table(cli, sweep_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "out"
    cli("sweep", sweep_file, "--out", out, "--workers", 2)
    return table(out)


def test_in_process_gives_the_cli_table(sweep_file, cli_table, tmp_path):
    rows = recede.sweep(sweep_file, out=tmp_path / "local")
    assert table(tmp_path / "local") == cli_table
    assert [r["index"] for r in rows] == list(range(8))
    assert [r["payload"] for r in rows] == [0] * 4 + [0.5] * 4
    assert all(r["status"] == "ok" and r["steps"] == 120 for r in rows)
    for row, csv_row in zip(rows, cli_table[1:]):
        assert repr(row["mismatch"]) == csv_row[1]
        assert repr(row["max_error_rad"]) == csv_row[cli_table[0].index("max_error_rad")]


def test_ray_tasks_give_the_cli_table(sweep_file, cli_table, tmp_path):
    # Three scenarios a task: three tasks, the last one short.
    rows = recede.sweep(sweep_file, out=tmp_path / "ray", backend="ray", chunk=3)
    assert table(tmp_path / "ray") == cli_table
    assert len(rows) == 8
    # The local instance started for the sweep is gone again.
    assert not ray.is_initialized()


def test_pyarrow_reads_the_table_and_the_trajectories(sweep_file, cli_table, tmp_path):
    recede.sweep(sweep_file, out=tmp_path, trajectories=True)
    sweep = pq.read_table(tmp_path / "sweep.parquet")
    assert sweep.num_rows == 8
    assert sweep.column_names[:4] == ["index", "mismatch", "payload", "status"]
    assert str(sweep.schema.field("mismatch").type) == "double"
    assert str(sweep.schema.field("limits_violated").type) == "bool"
    assert [repr(x) for x in sweep.column("mismatch").to_pylist()] == [
        row[1] for row in cli_table[1:]
    ]
    steps = pq.read_table(tmp_path / "trajectories.parquet")
    assert steps.num_rows == 8 * 120
    assert steps.column_names == ["index", "step", "t"] + [
        f"{s}_{j}" for s in ["q", "q_ref", "v", "v_ref", "u"] for j in ["joint1", "joint2"]
    ]
    assert steps.column("index").to_pylist()[::120] == list(range(8))


def test_a_scenario_that_cannot_run_is_a_row(tmp_path):
    path = tmp_path / "failing.toml"
    path.write_text(
        '[scenario]\nrobot = "planar_2link"\nduration = 0.1\n[sweep]\nmismatch = [1.0, 5000.0]\n'
    )
    rows = recede.sweep(path, out=tmp_path / "out")
    assert [r["status"] for r in rows] == ["ok", "error"]
    assert "mismatch" in rows[1]["message"]
    assert rows[1]["max_error_rad"] is None


@pytest.mark.parametrize(
    "text, keywords, needle",
    [
        ("[sweep]\nhorizn = [10]\n", {}, "did you mean `horizon`?"),
        ("[sweep]\npayload = [0]\n", {"backend": "dask"}, "backend: 'dask' is none of"),
        ("[sweep]\npayload = [0]\n", {"chunk": 0}, "chunk: 0 is not a number of scenarios"),
    ],
)
def test_bad_sweeps_say_what_is_wrong(tmp_path, text, keywords, needle):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(recede.Error, match=None) as raised:
        recede.sweep(path, out=tmp_path / "out", **keywords)
    assert needle in str(raised.value)
    assert not (tmp_path / "out").exists()


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(recede.Error, match="cannot read sweep file .*missing.toml"):
        recede.sweep(tmp_path / "missing.toml", out=tmp_path / "out")
