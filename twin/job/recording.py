"""One MCAP per job: the run recorder with the job file attached and the job's own topics.

Everything ``twin run`` records, plus ``/obstacles`` again at each placement (the stack as the
twin sees it), ``/job/events`` (job_started, picked, placed, box: the per-box figures,
job_finished or job_stopped) and, in the result metadata, the job's summary with its per-box
table (``boxes``). The job file is attached as ``scenario/<name>.toml``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from pathlib import Path

from twin.job.layout import pick_deg
from twin.job.spec import Job
from twin.pipeline import RunOptions
from twin.recording.metadata import RunInfo, log_path
from twin.recording.recorder import TIME_BASE_SIM, TIME_BASE_WALL, RunRecorder
from twin.recording.sinks import MessageSink


def start_job_recording(
    requested: Path | str | None,
    job: Job,
    options: RunOptions,
    from_box: int,
    *,
    force: bool = False,
    sinks: Iterable[MessageSink] = (),
) -> RunRecorder:
    """The recorder of a job, as ``start_run_recording`` is ``twin run``'s: stamped in wall
    time on the drives or the GUI, in simulated time otherwise."""
    from twin.model.urdf import urdf_path

    q = pick_deg(job)
    start = tuple(job.home_deg) if job.home_deg is not None else tuple(q)  # type: ignore[arg-type]
    info = RunInfo(
        kind="job",
        scenario=job.name,
        planner=options.planner,
        robot=job.robot,
        urdf_text=urdf_path().read_text(),
        start_deg=start,
        goal_deg=start,
        start_mm=job.robot.forward_deg(start).tolist(),
        target_mm=job.robot.forward_deg(start).tolist(),
        obstacles=job.fixed_obstacles(),
        margin_mm=job.margin_mm,
        driver=options.driver,
        scenario_file=str(job.path),
        scenario_text=job.text,
        parameters={"from_box": from_box, "options": dataclasses.asdict(options)},
    )
    path = log_path(requested, job.name, options.planner, options.driver, force=force)
    wall = options.driver != "sim" or options.gui
    return RunRecorder(path, info, time_base=TIME_BASE_WALL if wall else TIME_BASE_SIM, sinks=sinks)
