"""twin replay / compare / log info: Table 4 from recordings alone, checked against twin run."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from planner.obstacles import Sphere
from twin.analysis.compare import compare, joint_difference
from twin.analysis.replay import REQUIREMENT_FREE_MM, REQUIREMENT_OBSTACLES_MM, figures, resimulate
from twin.bench.record import SyntheticRun, synthetic_info
from twin.recording.reader import load
from twin.recording.recorder import CHANNELS, CYCLE_TOPICS, RunRecorder, record_plan

RUN_KEYS = (
    "final_error_mm",
    "final_position_mm",
    "target_mm",
    "max_tracking_error_mm",
    "min_clearance_mm",
    "duration_s",
    "planning_time_s",
    "path_cost_mm",
    "cycles",
    "stopped",
)


def _write(path: Path, run: SyntheticRun, obstacles=()) -> Path:
    info = synthetic_info(obstacles)
    with RunRecorder(path, info) as rec:
        run.feed(rec, info.robot)
    return path


@pytest.mark.parametrize(("scenario", "requirement"), [("paper-free", 3.0), ("detour-sphere", 6.0)])
def test_replay_reproduces_what_twin_run_printed(
    tmp_path: Path, twin_cli, scenario: str, requirement: float
) -> None:
    log = tmp_path / f"{scenario}.mcap"
    ran = twin_cli("run", scenario, "--log", str(log), "--json")
    assert ran.returncode == 0, ran.stderr
    run = ran.json()
    assert run["log"] == str(log)
    replayed = twin_cli("replay", str(log), "--json")
    assert replayed.returncode == 0, replayed.stderr
    rep = replayed.json()
    assert rep["final_error_mm"] == pytest.approx(run["final_error_mm"], abs=0.01)
    assert rep["final_position_mm"] == pytest.approx(run["final_position_mm"], abs=0.01)
    assert rep["target_mm"] == pytest.approx(run["target_mm"], abs=1e-9)
    assert rep["max_tracking_error_mm"] == pytest.approx(run["max_tracking_error_mm"], abs=1e-9)
    assert rep["duration_s"] == pytest.approx(run["duration_s"], abs=1e-6)
    assert rep["planning_time_s"] == pytest.approx(run["planning_time_s"])
    assert rep["path_cost_mm"] == pytest.approx(run["path_cost_mm"])
    assert rep["cycles"] == run["cycles"] and rep["stopped"] == run["stopped"]
    if run["min_clearance_mm"] is None:
        assert rep["min_clearance_mm"] is None
    else:
        assert rep["min_clearance_mm"] == pytest.approx(run["min_clearance_mm"], abs=1e-9)
    assert rep["requirement_mm"] == requirement
    assert rep["met"] == (run["final_error_mm"] <= requirement)
    assert rep["start_mm"] == pytest.approx([1100.0, 0.0, 750.555], abs=0.01)
    assert set(RUN_KEYS) <= set(rep)

    counts: Counter[str] = Counter()
    with open(log, "rb") as f:
        for _schema, channel, _msg in make_reader(f, validate_crcs=True).iter_messages():
            counts[channel.topic] += 1
    assert set(counts) == set(CHANNELS)
    for topic in CYCLE_TOPICS:
        assert counts[topic] == run["cycles"], topic
    with AnyReader([log]) as reader:
        decoded = Counter(
            c.topic for c, _t, raw in reader.messages() if reader.deserialize(raw, c.msgtype)
        )
    assert decoded == counts
    kinds = [e.kind for e in load(log).events]
    assert kinds[:2] == ["planned", "activated"] and kinds[-2:] == ["servo_off", "closed"]


def test_final_error_comes_from_the_last_measured_joints(tmp_path: Path) -> None:
    robot = synthetic_info().robot
    run = SyntheticRun.make(robot, 200)
    run.measured_rad[-1] += np.radians([0.02, -0.03, 0.01])
    rec = load(_write(tmp_path / "off.mcap", run))
    fig = figures(rec)
    expected = robot.forward(run.measured_rad[-1])
    target = robot.forward_deg(synthetic_info().goal_deg)
    assert np.allclose(fig.final_position_mm, expected)
    assert fig.final_error_mm == pytest.approx(float(np.linalg.norm(expected - target)))
    assert fig.requirement_mm == REQUIREMENT_FREE_MM
    assert fig.met == (fig.final_error_mm <= REQUIREMENT_FREE_MM)
    strict = figures(rec, tolerance_mm=fig.final_error_mm / 2)
    assert strict.met is False
    assert fig.max_tracking_error_mm == pytest.approx(float(run.tracking_error_mm.max()))
    assert fig.duration_s == pytest.approx(run.t_s[-1])


def test_obstacle_recordings_use_the_6_mm_requirement_and_min_clearance(tmp_path: Path) -> None:
    obstacles = (Sphere("ball", (0.0, 1800.0, 900.0), 300.0),)
    robot = synthetic_info().robot
    run = SyntheticRun.make(robot, 150, obstacles=obstacles, margin_mm=50.0)
    fig = figures(load(_write(tmp_path / "obs.mcap", run, obstacles)))
    assert fig.requirement_mm == REQUIREMENT_OBSTACLES_MM
    assert fig.min_clearance_mm == pytest.approx(float(run.clearance_mm.min()))


def test_resimulation_finds_the_collisions_an_independent_check_finds(tmp_path: Path) -> None:
    """A sphere on the end effector's path: the twin ("ee" model) flags the same cycles."""
    robot = synthetic_info().robot
    run = SyntheticRun.make(robot, 120)
    centre = run.ee_mm[60]
    obstacles = (Sphere("on_path", tuple(centre), 250.0),)
    rec = load(_write(tmp_path / "hit.mcap", run, obstacles))
    sim = resimulate(rec, model="ee")
    inside = np.linalg.norm(run.ee_mm - centre, axis=1) < 250.0 + rec.margin_mm
    assert sim.collisions == int(inside.sum()) > 0
    assert sim.first_collision_s == pytest.approx(run.t_s[np.argmax(inside)])
    assert sim.max_ee_mismatch_mm < 1e-3  # PyBullet's tool0 = the D-H point A
    far = (Sphere("far", (0.0, -3000.0, -1500.0), 100.0),)
    assert resimulate(load(_write(tmp_path / "miss.mcap", run, far))).collisions == 0


def test_plan_only_recording_replays_its_plan(tmp_path: Path, twin_cli) -> None:
    info = synthetic_info(kind="plan")
    path_deg = np.linspace(info.start_deg, info.goal_deg, 7)
    path_deg[-1] += (0.0, 0.5, 0.0)
    log = record_plan(
        tmp_path / "plan.mcap", info, path_deg, np.arange(7.0), info.robot.forward_deg(path_deg)
    )
    done = twin_cli("replay", str(log), "--json")
    assert done.returncode == 7, done.stderr  # nothing was run: the requirement cannot be judged
    assert done.stderr.strip() == (
        "twin replay: cannot be judged: a plan-only recording: nothing was executed"
    )
    rep = done.json()
    final = info.robot.forward_deg(path_deg[-1])
    assert rep["kind"] == "plan" and rep["cycles"] == 0
    assert rep["final_position_mm"] is None and rep["final_error_mm"] is None
    assert rep["final_reason"] == "a plan-only recording: nothing was executed"
    assert rep["met"] is None and rep["verdict"] == "cannot be judged"
    assert rep["planned_error_mm"] == pytest.approx(float(np.linalg.norm(final - info.target_mm)))
    assert rep["max_tracking_error_mm"] is None and rep["duration_s"] == pytest.approx(6.0)


def test_replay_errors_are_one_line_with_exit_2(tmp_path: Path, twin_cli) -> None:
    log = _write(tmp_path / "ok.mcap", SyntheticRun.make(synthetic_info().robot, 20))
    for args, words in [
        (("replay", str(log), "--tolerance", "-1"), "--tolerance -1.0 mm outside"),
        (("replay", str(tmp_path / "none.mcap")), "no such recording"),
        (("compare", str(log)), "at least two"),
    ]:
        done = twin_cli(*args)
        assert done.returncode == 2, args
        assert words in done.stderr and len(done.stderr.strip().splitlines()) == 1
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log.read_bytes()[:5000])
    done = twin_cli("replay", str(cut))
    assert done.returncode == 2 and "twin log recover" in done.stderr


def test_compare_differences_match_an_independent_interpolation(tmp_path: Path) -> None:
    robot = synthetic_info().robot
    a = SyntheticRun.make(robot, 300, lag_s=0.05)
    b = SyntheticRun.make(robot, 250, dt_s=0.012, lag_s=0.15)
    ra, rb = load(_write(tmp_path / "a.mcap", a)), load(_write(tmp_path / "b.mcap", b))
    diff = joint_difference(ra, rb)
    t_hi = min(a.t_s[-1], b.t_s[-1])
    keep = a.t_s <= t_hi
    qa = np.degrees(a.measured_rad[keep])
    qb = np.column_stack(
        [np.interp(a.t_s[keep], b.t_s, np.degrees(b.measured_rad[:, j])) for j in range(3)]
    )
    assert diff.samples == int(keep.sum())
    assert np.allclose(diff.max_abs_deg, np.max(np.abs(qb - qa), axis=0))
    assert np.allclose(diff.rms_deg, np.sqrt(np.mean((qb - qa) ** 2, axis=0)))
    same = compare([ra, ra])
    assert np.all(same.differences[0].max_abs_deg == 0.0)
    assert len(same.table()[0]) == 3


def test_compare_and_log_info_commands(tmp_path: Path, twin_cli) -> None:
    robot = synthetic_info().robot
    a = _write(tmp_path / "a.mcap", SyntheticRun.make(robot, 100))
    b = _write(tmp_path / "b.mcap", SyntheticRun.make(robot, 100, lag_s=0.1))
    text = twin_cli("compare", str(a), str(b))
    assert text.returncode == 0, text.stderr
    assert "actual final position" in text.stdout and "joint1 max" in text.stdout
    js = twin_cli("compare", str(a), str(b), "--json").json()
    assert len(js["runs"]) == 2 and js["joint_differences"][0]["samples"] == 100
    info = twin_cli("log", "info", str(a), "--json").json()
    counts = {c["topic"]: c["messages"] for c in info["channels"]}
    assert counts["/joint_states"] == 100 and info["profile"] == "ros2"
    assert "palletizer.result" in info["metadata"]


def test_twin_plan_recording_replays_the_plan_figures(tmp_path: Path, twin_cli) -> None:
    log = tmp_path / "plan.mcap"
    planned = twin_cli("plan", "detour-sphere", "--no-optimum", "--json", "--log", str(log))
    assert planned.returncode == 0, planned.stderr
    plan = planned.json()
    assert plan["log"] == str(log)
    rep = twin_cli("replay", str(log), "--json").json()
    assert rep["kind"] == "plan" and rep["planner"] == plan["planner"]
    assert rep["planning_time_s"] == pytest.approx(plan["planning_time_s"])
    assert rep["path_cost_mm"] == pytest.approx(plan["path_cost_mm"])
    assert rep["planned_error_mm"] < 1.0 and rep["final_error_mm"] is None and rep["met"] is None
    rec = load(log)
    assert rec.metadata["grid_path_deg"][0] == pytest.approx([0.0, 150.0, 210.0])
    assert rec.counts["/tf"] == len(rec.plan.times_s) > 2


def test_hardware_run_over_modbus_is_recorded_and_replayed(tmp_path: Path, twin_cli) -> None:
    """twin run on the drives (the servo emulator as a process, Modbus TCP): wall-clock time."""
    from twin.bench.bus import servo_sim

    log = tmp_path / "modbus.mcap"
    with servo_sim(tmp_path, "--start-deg", "0,150,210") as sim:
        ran = twin_cli(
            "run", "paper-free", "--driver", "modbus", "--host", "127.0.0.1", "--port",
            str(sim.port), "--commissioning", "emulator", "--arm", "--json", "--log", str(log),
        )  # fmt: skip
        sim.stop()
    assert ran.returncode == 0, ran.stderr
    run = ran.json()
    rep = twin_cli("replay", str(log), "--json").json()
    assert rep["driver"] == "modbus" and rep["cycles"] == run["cycles"]
    assert rep["final_error_mm"] == pytest.approx(run["final_error_mm"], abs=0.01)
    # the recording stamps a cycle when it receives the sample, the loop when it asked for it
    assert rep["duration_s"] == pytest.approx(run["duration_s"], abs=0.05)
    rec = load(log)
    assert np.all(np.diff(rec.t_s) > 0)  # monotonic wall time, one stamp per cycle
    # wall time: the closing event is stamped when the file was closed (it was ~0.9 s early,
    # the epoch having been taken before planning and the clock started after it)
    assert rec.metadata["time_base"] == "wall" and rec.events[-1].kind == "closed"
    closed_ns = rec.epoch_ns + round(rec.events[-1].t_s * 1e9)
    assert -0.02e9 < log.stat().st_mtime_ns - closed_ns < 0.3e9  # mtime: a coarse clock
    assert rec.t_s[0] > rec.events[0].t_s  # the first sample after the planning, not at 0
    assert rec.metadata["options"]["arm"] is True


def _killed_copy(rec: RunRecorder, dst: Path) -> Path:
    """What a SIGKILL would leave now: the bytes flushed so far, no summary, no result."""
    rec.out.flush()
    dst.write_bytes(rec.path.read_bytes())
    return dst


def test_a_run_killed_before_its_loop_replays_as_incomplete(tmp_path: Path, twin_cli) -> None:
    from twin.recording.recover import recover

    info = synthetic_info()
    with RunRecorder(tmp_path / "run.mcap", info) as rec:
        rec.event(0.0, "planned", planner="hmdp", planning_time_s=0.02, path_cost_mm=5100.0)
        _killed_copy(rec, tmp_path / "killed.mcap")
    recover(tmp_path / "killed.mcap", tmp_path / "fixed.mcap")
    done = twin_cli("replay", str(tmp_path / "fixed.mcap"), "--json")
    assert done.returncode == 7 and "Traceback" not in done.stderr
    assert done.stderr.startswith("twin replay: cannot be judged: incomplete recording: the run")
    assert len(done.stderr.strip().splitlines()) == 1
    rep = done.json()
    assert rep["complete"] is False and rep["cycles"] == 0
    assert rep["final_position_mm"] is None and rep["final_error_mm"] is None and rep["met"] is None
    assert rep["final_reason"].startswith("incomplete recording: the run was cut at t = 0.00 s")
    assert rep["planning_time_s"] == 0.05 and rep["path_cost_mm"] == 6004.0  # still known


def test_a_run_cut_mid_move_says_where_and_gives_what_it_can(tmp_path: Path, twin_cli) -> None:
    """The recovered prefix of a killed run: the last measured sample, never a final one."""
    from twin.recording.recover import recover

    info = synthetic_info()
    run = SyntheticRun.make(info.robot, 400)
    with RunRecorder(tmp_path / "run.mcap", info, flush_period_s=0.5) as rec:
        rec.plan(0.0, run.plan_deg, run.plan_times_s, info.robot.forward_deg(run.plan_deg))
        for k in range(251):  # flushed at 0.5 s of run time: 2.50 s is on disk after the last
            tracking = float(run.tracking_error_mm[k])
            rec.cycle(float(run.t_s[k]), run.measured_rad[k], run.commanded_rad[k],
                      run.velocity_rad_s[k], run.ee_mm[k], tracking, 1e9)  # fmt: skip
        _killed_copy(rec, tmp_path / "killed.mcap")
    recover(tmp_path / "killed.mcap", tmp_path / "fixed.mcap")
    done = twin_cli("replay", str(tmp_path / "fixed.mcap"))
    assert done.returncode == 7, done.stderr
    assert "incomplete recording: the run was cut at t = 2.50 s" in done.stderr
    assert "INCOMPLETE" in done.stdout and "stopped" in done.stdout
    rep = twin_cli("replay", str(tmp_path / "fixed.mcap"), "--json").json()
    last = info.robot.forward(run.measured_rad[250])
    assert rep["cycles"] == 251 and rep["cut_at_s"] == pytest.approx(2.5)
    assert rep["final_position_mm"] is None and rep["stopped"] is None
    assert rep["last_position_mm"] == pytest.approx(last.tolist())
    assert rep["last_error_mm"] == pytest.approx(float(np.linalg.norm(last - info.target_mm)))
    assert rep["max_tracking_error_mm"] == pytest.approx(float(run.tracking_error_mm[:251].max()))


def test_a_closed_run_with_no_sample_is_not_a_success(tmp_path: Path, twin_cli) -> None:
    info = synthetic_info()
    with RunRecorder(tmp_path / "empty.mcap", info) as rec:
        rec.set_result({"stopped": None})
    done = twin_cli("replay", str(tmp_path / "empty.mcap"), "--json")
    assert done.returncode == 7
    assert done.json()["final_reason"] == "the run recorded no measured sample"


def test_the_approach_to_the_start_is_its_own_phase(tmp_path: Path) -> None:
    """An arm standing off the start moves there first: measured initial position, two phases."""
    info = synthetic_info()
    robot = info.robot
    run = SyntheticRun.make(robot, 300, lag_s=0.0)
    off_deg = np.asarray(info.start_deg) + np.array([5.0, -4.0, 3.0])
    approach = 60  # cycles, 0.6 s: a straight joint move from off_deg to the start
    s = np.linspace(0.0, 1.0, approach, endpoint=False)[:, None]
    ramp = np.radians(off_deg + s * (np.asarray(info.start_deg) - off_deg))
    q = np.vstack((ramp, run.measured_rad))
    t = np.arange(len(q)) * 0.01
    with RunRecorder(tmp_path / "approach.mcap", info) as rec:
        rec.plan(0.0, np.degrees(q[::10]), t[::10], robot.forward(q[::10]))
        for k in range(len(q)):
            rec.cycle(float(t[k]), q[k], q[k], None, robot.forward(q[k]), 0.5, np.inf)
        rec.set_result({"stopped": None})
    fig = figures(load(tmp_path / "approach.mcap"))
    assert np.allclose(fig.initial_position_mm, robot.forward_deg(off_deg))
    assert not np.allclose(fig.initial_position_mm, fig.start_mm)
    assert [p.name for p in fig.phases] == ["approach", "plan"]
    first, second = fig.phases
    assert first.start_s == 0.0 and first.end_s == pytest.approx(0.6)
    assert first.samples == approach and second.samples == len(q) - approach
    expected = robot.forward(ramp)
    travel = float(np.sum(np.linalg.norm(np.diff(expected, axis=0), axis=1)))
    assert first.ee_travel_mm == pytest.approx(travel)
    assert np.allclose(second.start_position_mm, robot.forward_deg(info.start_deg))
    assert fig.verdict == "met" and fig.final_error_mm < 1e-6
    plain = figures(load(_write(tmp_path / "plain.mcap", run)))
    assert [p.name for p in plain.phases] == ["plan"]


@pytest.mark.slow
def test_a_drive_run_off_the_start_reports_its_approach(tmp_path: Path, twin_cli) -> None:
    """The drives stand 4-6° off the scenario's start: the run moves there first, and the
    replay says so: the measured initial position, then the approach as its own phase."""
    from twin.bench.bus import servo_sim

    log = tmp_path / "off.mcap"
    with servo_sim(tmp_path, "--start-deg", "6,146,215") as sim:
        ran = twin_cli(
            "run", "paper-free", "--driver", "modbus", "--host", "127.0.0.1", "--port",
            str(sim.port), "--commissioning", "emulator", "--arm", "--json", "--log", str(log),
        )  # fmt: skip
        sim.stop()
    assert ran.returncode == 0, ran.stderr
    replayed = twin_cli("replay", str(log), "--json")
    assert replayed.returncode == 0, replayed.stderr
    rep = replayed.json()
    robot = synthetic_info().robot
    assert rep["initial_position_mm"] == pytest.approx(
        robot.forward_deg([6.0, 146.0, 215.0]).tolist(), abs=1.0
    )
    assert rep["start_mm"] == pytest.approx([1100.0, 0.0, 750.555], abs=0.01)
    approach, planned = rep["phases"]
    assert (approach["name"], planned["name"]) == ("approach", "plan")
    assert approach["start_s"] == 0.0 < approach["end_s"] == planned["start_s"]
    # it ends when the command reaches the start; the measured arm follows a few mm behind
    assert approach["end_position_mm"] == pytest.approx([1100.0, 0.0, 750.555], abs=20.0)
    assert approach["ee_travel_mm"] > 100.0 and planned["ee_travel_mm"] > 4000.0
    text = twin_cli("replay", str(log)).stdout
    assert "approach " in text and "initial position" in text and "measured" in text
