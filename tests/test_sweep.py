"""Sweeps: the spec's checks, a sweep on a local Ray instance against the same runs one by one,
an interrupted sweep resumed, and the CLI end to end on the local pool."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from twin.errors import InputError
from twin.sweep import expand, load_spec, run_one, run_sweep
from twin.sweep.table import read_rows

# 8 short runs: the detour sphere at two positions × 4 noise seeds, planned on the 5° grid.
SMALL = """
name = "small"
scenario = "detour-sphere"
[base]
resolution_deg = 5.0
servo_noise_deg = 0.01
servo_lag_ms = 20
[vary]
"obstacles.sphere.center_x_mm" = { min = 700, max = 1100, steps = 2 }
seed = [0, 1, 2, 3]
"""
# The values the table must agree on with a run made alone (times differ, the physics not).
SAME = ("feasible", "path_cost_mm", "final_error_mm", "max_tracking_error_mm", "min_clearance_mm")


def write_spec(tmp_path: Path, text: str = SMALL) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(text)
    return path


def test_expand_grid_gives_every_combination_with_stable_ids(tmp_path: Path) -> None:
    spec = load_spec(write_spec(tmp_path))
    jobs = expand(spec, tmp_path)
    assert len(jobs) == 8
    assert {(j.params["obstacles.sphere.center_x_mm"], j.params["seed"]) for j in jobs} == {
        (x, s) for x in (700.0, 1100.0) for s in range(4)
    }
    assert all(j.params["resolution_deg"] == 5.0 for j in jobs)
    assert [j.run_id for j in jobs] == [j.run_id for j in expand(spec, tmp_path / "other")]
    assert len({j.run_id for j in jobs}) == 8


def test_random_sample_is_seeded_and_inside_the_ranges(tmp_path: Path) -> None:
    text = SMALL.replace('name = "small"', 'name = "r"\nsample = "random"\nsamples = 20')
    text = text.replace(", steps = 2", "")
    spec = load_spec(write_spec(tmp_path, text))
    jobs = expand(spec, tmp_path)
    xs = [j.params["obstacles.sphere.center_x_mm"] for j in jobs]
    assert len(jobs) == 20 and all(700 <= x <= 1100 for x in xs) and len(set(xs)) == 20
    assert xs == [j.params["obstacles.sphere.center_x_mm"] for j in expand(spec, tmp_path)]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("[vary]", "[vary]\nspeed_deg = [1, 2]"), "vary.speed_deg: unknown parameter"),
        (("steps = 2", "steps = 0"), "a grid range needs steps"),
        (("min = 700", "min = 1700"), "min 1700 is above max 1100"),
        (("seed = [0, 1, 2, 3]", "seed = []"), "vary.seed: an empty list"),
        (("[base]", "[base]\nplanner = 'magic'"), "base.planner: 'magic' is not one of"),
        (('name = "small"', 'name = "s"\nsample = "sobol"'), "'sobol' is neither"),
        (('name = "small"', 'name = "s"\ncolour = 1'), "unknown field 'colour'"),
    ],
)
def test_bad_specs_are_one_line_errors_naming_the_field(
    tmp_path: Path, change: tuple[str, str], message: str
) -> None:
    path = write_spec(tmp_path, SMALL.replace(*change))
    with pytest.raises(InputError, match=message) as info:
        load_spec(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_an_obstacle_the_scenario_lacks_is_a_failed_row_naming_it(tmp_path: Path) -> None:
    spec = load_spec(write_spec(tmp_path, SMALL.replace("obstacles.sphere", "obstacles.ball")))
    row = run_one(expand(spec, tmp_path)[0])
    assert row["feasible"] is None
    assert "no obstacle 'ball'" in row["error"] and "sphere" in row["error"]


def test_without_ray_the_sweep_says_how_to_install_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    spec = load_spec(write_spec(tmp_path))
    with pytest.raises(InputError, match=r"palletizer-twin\[sweep\].*--engine local"):
        run_sweep(spec, tmp_path / "out", engine="ray")
    assert not (tmp_path / "out" / "results.csv").exists()


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_a_sweep_on_ray_matches_the_same_runs_one_by_one(tmp_path: Path, local_ray) -> None:
    spec = load_spec(write_spec(tmp_path))
    outcome = run_sweep(spec, tmp_path / "ray", engine="ray", workers=2)
    assert (outcome.finished, outcome.failures, outcome.interrupted) == (8, 0, False)
    rows = {r["run_id"]: r for r in read_rows(outcome.csv_path)}
    assert len(rows) == 8

    import pyarrow.parquet as pq

    table = pq.read_table(outcome.parquet_path).to_pylist()
    assert sorted(r["run_id"] for r in table) == sorted(rows)
    assert all(isinstance(r["final_error_mm"], float) for r in table)

    for job in expand(spec, tmp_path / "alone"):
        alone = run_one(job)
        swept = rows[job.run_id]
        assert Path(swept["log"]).is_file() and Path(alone["log"]).is_file()
        for key in SAME:
            assert swept[key] == pytest.approx(alone[key], rel=1e-9), (job.params, key)
        assert swept["stopped"] is None and alone["stopped"] is None


@pytest.mark.slow
def test_an_interrupted_sweep_resumes_where_it_stopped(tmp_path: Path) -> None:
    spec = load_spec(write_spec(tmp_path))
    out = tmp_path / "out"
    seen: list[str] = []

    def interrupt_after_three(row: dict, _failures: int) -> None:
        seen.append(row["run_id"])
        if len(seen) == 3:
            raise KeyboardInterrupt  # what Ctrl-C does in the driver

    first = run_sweep(spec, out, engine="local", workers=2, progress=interrupt_after_three)
    assert first.interrupted and first.finished == 3
    assert [r["run_id"] for r in read_rows(first.csv_path)] == seen
    assert first.parquet_path is not None and first.parquet_path.is_file()

    with pytest.raises(InputError, match="--resume"):
        run_sweep(spec, out, engine="local", workers=2)
    second = run_sweep(spec, out, engine="local", workers=2, resume=True)
    assert (second.skipped, second.finished, second.interrupted) == (3, 5, False)
    ids = [r["run_id"] for r in read_rows(second.csv_path)]
    assert len(ids) == len(set(ids)) == 8
    assert set(ids) == {j.run_id for j in expand(spec, out)}
    assert not set(seen) & {r["run_id"] for r in second.rows}


@pytest.mark.slow
def test_cli_sweep_writes_the_table_summary_and_plots(tmp_path: Path) -> None:
    spec = write_spec(tmp_path, SMALL.replace("seed = [0, 1, 2, 3]", "seed = [0]"))
    out = tmp_path / "out"
    twin = [sys.executable, "-m", "twin.cli.app", "sweep", str(spec), "--out", str(out)]
    done = subprocess.run(
        [*twin, "--engine", "local", "--workers", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["runs"] == report["finished_now"] == 2
    assert report["summary"]["failures"] == 0
    with open(out / "results.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == 2
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["per_parameter"]) == {"obstacles.sphere.center_x_mm"}
    for name in ("error_vs_noise.png", "planning_time_vs_obstacles.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    again = subprocess.run([*twin, "--engine", "local"], capture_output=True, text=True)
    assert again.returncode == 2 and "--resume" in again.stderr


def test_an_obstacle_switched_off_leaves_the_scenario_without_it(tmp_path: Path) -> None:
    text = SMALL.replace("seed = [0, 1, 2, 3]", 'seed = [0]\n"obstacles.sphere.enabled" = [false]')
    spec = load_spec(write_spec(tmp_path, "optimum = true\n" + text))
    row = run_one(expand(spec, tmp_path)[0])
    assert row["obstacle_count"] == 0 and row["feasible"] is True
    assert row["min_clearance_mm"] is None  # no obstacle: no clearance to report
    assert row["optimum_cost_mm"] <= row["path_cost_mm"]  # Dijkstra on the same 5° grid
    assert row["cost_ratio"] == pytest.approx(row["path_cost_mm"] / row["optimum_cost_mm"])


@pytest.mark.slow
def test_ctrl_c_on_the_cli_keeps_the_rows_and_resume_finishes(tmp_path: Path) -> None:
    import os
    import signal
    import time

    spec, out = write_spec(tmp_path), tmp_path / "out"
    twin = [sys.executable, "-m", "twin.cli.app", "sweep", str(spec), "--out", str(out)]
    proc = subprocess.Popen(
        [*twin, "--engine", "local", "--workers", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's Ctrl-C reaches it
    )
    deadline = time.monotonic() + 120
    while not (out / "results.csv").exists() or len(read_rows(out / "results.csv")) < 2:
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    kept = read_rows(out / "results.csv")
    assert 2 <= len(kept) < 8 and (out / "results.parquet").is_file()
    done = subprocess.run(
        [*twin, "--engine", "local", "--workers", "2", "--resume", "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["skipped"] == len(kept)
    assert len({r["run_id"] for r in read_rows(out / "results.csv")}) == 8


@pytest.mark.slow
def test_a_modbus_run_drives_its_own_servo_emulator(tmp_path: Path) -> None:
    text = SMALL.replace("seed = [0, 1, 2, 3]", 'driver = ["modbus"]').replace(
        ", steps = 2", ", steps = 1"
    )
    spec = load_spec(write_spec(tmp_path, text))
    (job,) = expand(spec, tmp_path)
    row = run_one(job)
    assert row["error"] is None and row["stopped"] is None and row["feasible"] is True
    assert row["final_error_mm"] < 6.0 and Path(row["log"]).is_file()
    with open(row["log"], "rb") as f:
        from mcap.reader import make_reader

        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert json.loads(meta["palletizer.run"]["options"])["driver"] == "modbus"


@pytest.mark.slow
def test_address_sends_the_sweep_to_a_running_ray_cluster(tmp_path: Path, local_ray) -> None:
    address = local_ray.get_runtime_context().gcs_address  # the instance this test started
    spec = write_spec(tmp_path, SMALL.replace("seed = [0, 1, 2, 3]", "seed = [0]"))
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-m", "twin.cli.app", "sweep", str(spec), "--out", str(out),
         "--address", address, "--json"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert (report["engine"], report["workers"], report["finished_now"]) == ("ray", 2, 2)
    assert local_ray.is_initialized()  # the sweep left the cluster it joined running
    assert [r["feasible"] for r in read_rows(out / "results.csv")] == [True, True]


def test_scenarios_vary_like_any_parameter(tmp_path: Path) -> None:
    (tmp_path / "mine.toml").write_text(load_scenario_text("pallet"))
    text = SMALL.replace(
        '"obstacles.sphere.center_x_mm" = { min = 700, max = 1100, steps = 2 }', ""
    )
    text = text.replace("[vary]", '[vary]\nscenario = ["paper-free", "mine.toml"]')
    spec = load_spec(write_spec(tmp_path, text))
    jobs = expand(spec, tmp_path)
    assert len(jobs) == 8 and len({j.run_id for j in jobs}) == 8
    assert {j.scenario for j in jobs} == {"paper-free", str((tmp_path / "mine.toml").resolve())}
    assert all(j.params["scenario"] == j.scenario for j in jobs)
    assert spec.param_keys[-2:] == ["scenario", "seed"]


def load_scenario_text(name: str) -> str:
    from twin.model.scenario import load_scenario

    return load_scenario(name).text


def test_pool_workers_start_warm_with_one_thread_and_leave_this_process_alone() -> None:
    import os

    from twin.sweep.engine import LocalEngine
    from twin.threads import THREAD_ENV

    before = {k: os.environ.get(k) for k in THREAD_ENV}
    engine = LocalEngine(2, THREAD_ENV)
    try:
        for name, value in THREAD_ENV.items():
            assert engine.pool.submit(os.getenv, name).result() == value
        assert engine.pool.submit(_has_module, "twin.execution.loop").result()
    finally:
        engine.close()
    assert {k: os.environ.get(k) for k in THREAD_ENV} == before


def _has_module(name: str) -> bool:
    return name in sys.modules
