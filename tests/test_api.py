"""The library API: a notebook's few lines work, it validates like the CLI, and it is documented."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import twin
from twin.errors import InputError, NoPathError, ScenarioError

REPO = Path(__file__).resolve().parent.parent


def test_the_readme_flow_in_a_few_lines(tmp_path: Path) -> None:
    scenario = twin.load_scenario("paper-free")
    result = twin.plan(scenario, planner="hmdp", resolution_deg=5)
    assert result.feasible and result.optimum_cost_mm is None  # the optimum is opt-in
    report = twin.run_plan(scenario, result, driver="mock", log=tmp_path / "run.mcap")
    assert isinstance(report, twin.RunReport) and report.met and report.stopped is None
    assert report.planner == "hmdp" and report.planning_time_s == result.planning_time_s
    figures = twin.replay(report.log)
    assert figures.met and figures.final_error_mm == pytest.approx(report.final_error_mm, abs=1e-6)
    assert twin.load_recording(report.log).metadata["driver"] == "mock"


def test_run_report_has_exactly_the_keys_of_twin_run_json(twin_cli, tmp_path: Path) -> None:
    out = twin_cli("run", "paper-free", "--driver", "mock", "--json", "--log", str(tmp_path / "a"))
    assert out.returncode == 0, out.stderr
    fields = {f.name for f in dataclasses.fields(twin.RunReport)}
    assert set(out.json()) == fields
    assert out.json()["met"] is True and out.json()["requirement_mm"] == 3.0


def test_the_same_plan_on_two_drivers() -> None:
    scenario = twin.load_scenario("detour-sphere")
    result = twin.plan(scenario, resolution_deg=5)
    mock = twin.run_plan(scenario, result, driver="mock")
    sim = twin.run_plan(scenario, result, driver="sim")
    np.testing.assert_allclose(mock.waypoints_deg, sim.waypoints_deg)
    assert mock.driver == "mock" and sim.driver == "sim" and mock.log is None
    assert mock.final_error_mm < 1e-6 < sim.final_error_mm < 6.0


def test_make_scenario_validates_like_a_file() -> None:
    scenario = twin.make_scenario(
        name="mine",
        margin_mm=50,
        start={"joints_deg": [0, 150, 210]},
        goal={"position_mm": [-1850.0, 3204.3, 750.6]},
        obstacles=[{"type": "sphere", "center_mm": [901, 631, 750], "radius_mm": 200}],
    )
    assert scenario.has_obstacles and scenario.name == "mine"
    assert "[[obstacles]]" in scenario.text  # recordings attach the equivalent TOML
    with pytest.raises(ScenarioError, match=r"start\.joints_deg: must be a list of 3 numbers"):
        twin.make_scenario(start={"joints_deg": [0, 150]}, goal={"joints_deg": [120, 30, 330]})


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda: twin.PlanOptions(resolution_deg=0.1),
            r"--resolution 0\.1 deg outside \[0\.5, 30\]",
        ),
        (lambda: twin.PlanOptions(resolution_deg=45), r"\(PlanOptions\.resolution_deg\)"),
        (lambda: twin.PlanOptions(planner="dfs"), r"--planner 'dfs': choose one of hmdp"),
        (lambda: twin.PlanOptions(p_execute=0.2), r"--p-execute 0\.2 outside"),
        (lambda: twin.RunOptions(rate_hz=0), r"--rate 0 Hz outside \[1, 1000\]"),
        (lambda: twin.RunOptions(servo_noise_deg=2.0), r"RunOptions\.servo_noise_deg"),
        (lambda: twin.RunOptions(driver="modbus"), r"exactly one of --host or --serial"),
        (lambda: twin.RunOptions(driver="robot"), r"choose one of sim, modbus, mock"),
        (lambda: twin.plan("paper-free", resolution=2), r"PlanOptions has no field resolution"),
        (lambda: twin.run("paper-free", rate_hz=-1), r"--rate -1 Hz outside"),
    ],
)
def test_the_api_refuses_what_the_cli_refuses(call, message: str) -> None:
    with pytest.raises(InputError, match=message):
        call()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["plan", "paper-free", "--resolution", "45"], "(PlanOptions.resolution_deg)"),
        (["run", "paper-free", "--servo-noise-deg", "2"], "(RunOptions.servo_noise_deg)"),
    ],
)
def test_the_cli_refuses_with_the_api_s_message(twin_cli, argv: list[str], message: str) -> None:
    out = twin_cli(*argv)
    assert out.returncode == 2 and message in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_run_plan_refuses_an_infeasible_plan() -> None:
    result = twin.plan("paper-sphere", resolution_deg=5)
    assert not result.feasible and "upper_arm" in result.reason
    with pytest.raises(NoPathError, match="upper_arm"):
        twin.run_plan("paper-sphere", result, driver="mock")


def test_import_twin_is_lazy() -> None:
    code = "import sys, twin; print('numpy' in sys.modules, 'twin.pipeline' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
    assert set(twin.__all__) <= set(dir(twin))
    with pytest.raises(AttributeError):
        twin.no_such_name  # noqa: B018


def test_every_exported_name_is_documented_in_api_md() -> None:
    text = (REPO / "docs" / "API.md").read_text()
    documented = set(re.findall(r"^#{2,3} `(?:twin\.)?(\w+)", text, flags=re.MULTILINE))
    missing = sorted(set(twin.__all__) - documented)
    assert not missing, f"in twin.__all__ but without a heading in docs/API.md: {missing}"
    for name in twin.__all__:
        getattr(twin, name)  # every exported name resolves


def test_the_code_blocks_of_api_md_run_in_order(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    blocks = re.findall(r"```python\n(.*?)```", (REPO / "docs" / "API.md").read_text(), re.S)
    assert len(blocks) > 20
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {}
    for block in blocks:
        exec(compile(block, "docs/API.md", "exec"), namespace)
    assert (tmp_path / "figures" / "trajectory_3d.png").is_file()
    assert "--rate 0 Hz outside [1, 1000] (RunOptions.rate_hz)" in capsys.readouterr().out


@pytest.mark.slow
def test_the_readme_typical_use_from_python_runs(tmp_path: Path, monkeypatch) -> None:
    """The README's Python block, against a real ``twin servo-sim`` on a free port."""
    from twin.bench.bus import servo_sim

    (block,) = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), re.S)
    monkeypatch.chdir(tmp_path)
    with servo_sim(tmp_path) as sim:
        code = block.replace("port=5020", f"port={sim.port}")
        assert code != block
        namespace: dict[str, object] = {}
        exec(compile(code, "README.md", "exec"), namespace)
        sim.stop()
    assert namespace["report"].met and namespace["comparison"].differences  # type: ignore[attr-defined]
    assert (tmp_path / "figures" / "trajectory_3d.png").is_file()
