"""The job file and its check: exact, hand-computed footprints, overlaps, overhangs and reach."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from planner.collision import CollisionChecker
from planner.kinematics import Palletizer, Payload
from planner.obstacles import Box
from twin.errors import ScenarioError
from twin.job.footprint import Footprint, bounds_gap_mm, gap_mm, overhang_mm, overlap_mm
from twin.job.layout import check_job, footprint, placements, refuse_unbuildable
from twin.job.load import builtin_names, load_job, parse_job

EUR = Path(__file__).resolve().parent.parent / "twin" / "jobs" / "eur-4x3.toml"


def job_text(boxes: str, extra: str = "") -> str:
    """eur-4x3 with one listed layer instead of its columns."""
    text = EUR.read_text()
    head = text[: text.index("[[layers]]")]
    return head + f'[[layers]]\nkind = "list"\nboxes_mm = {boxes}\n' + extra


def test_rectangles_overlap_by_hand() -> None:
    a = Footprint((0, 0), (200, 100), 0)
    assert overlap_mm(a, Footprint((150, 0), (200, 100), 0)) == pytest.approx(50)
    # turned 90°: x in [-50, 50]; the other spans x in [20, 220]: 30 mm deep
    turned = Footprint((0, 0), (200, 100), 90)
    assert overlap_mm(turned, Footprint((120, 0), (200, 100), 0)) == pytest.approx(30)
    assert overlap_mm(a, Footprint((300, 0), (200, 100), 0)) == 0.0


def test_rectangle_gaps_and_overhang_by_hand() -> None:
    assert gap_mm(Footprint((0, 0), (200, 100), 0), Footprint((300, 0), (200, 100), 0)) == (
        pytest.approx(100)
    )
    diamond = Footprint((0, 0), (100, 100), 45)  # corner at x = 50·√2
    square = Footprint((200, 0), (100, 100), 0)  # left edge at x = 150
    assert gap_mm(diamond, square) == pytest.approx(150 - 50 * math.sqrt(2))
    assert bounds_gap_mm(diamond, square) == pytest.approx(150 - 50 * math.sqrt(2))
    assert overhang_mm(Footprint((0, 350), (200, 100), 90), (0, 0), (800, 800)) == (
        pytest.approx(50)
    )


def test_builtins_load_and_pass_the_check() -> None:
    assert {"eur-4x3", "fence-detour"} <= set(builtin_names())
    for name in builtin_names():
        job = load_job(name)
        check = refuse_unbuildable(job)
        assert len(check.placements) == job.boxes_total >= 12


def test_boxes_on_the_pallet_axis_turn_with_theta1(tmp_path: Path) -> None:
    # x = 0 on a pallet centred at x = 0: θ1 = 90°, the 230 mm radial edge lies along y.
    job = parse_job(tmp_path / "j.toml", job_text("[[0, 0], [0, 200]]"))
    plan = placements(job)
    assert [p.place_deg[0] for p in plan] == pytest.approx([90.0, 90.0])
    fp = footprint(job, plan[0])
    assert fp.half_bounds_mm() == pytest.approx([85.0, 115.0])
    problems = check_job(job).problems  # built far first: (0, 200) is box 1
    assert problems == [
        "box 2 (layer 1, index 1): at its place the payload hits box_L1_2",
        "box 2 (layer 1, index 1): above its place the payload hits box_L1_2",
        "box 2 (layer 1, index 1): overlaps box 1 (layer 1, index 2) by 30.0 mm",
    ]


def test_check_names_outside_close_and_unreachable_boxes(tmp_path: Path) -> None:
    # 500 + 115 = 615 > 600 (half the rotated EUR pallet's length): 15 mm over the edge;
    # 240 apart: 10 mm between the bounds, less than the 20 mm margin; 5 m away: no IK.
    job = parse_job(tmp_path / "j.toml", job_text("[[0, 500], [0, -200], [0, -440], [0, 5000]]"))
    problems = check_job(job).problems
    text = "\n".join(problems)
    assert "layer 1, index 1): outside the pallet by 15.0 mm" in text
    assert "index 3): its bounds are 10.0 mm from those of box" in text
    assert "index 4): unreachable: no joint solution" in text
    with pytest.raises(ScenarioError, match=r"j\.toml: box .* \(layer 1, index 4\): unreachable"):
        refuse_unbuildable(job)


def test_bad_job_file_lines_name_the_field(tmp_path: Path) -> None:
    text = (
        EUR.read_text()
        .replace('type = "EUR"', 'type = "CHEP"')
        .replace("mass_kg = 8", "mass_kg = -1")
    )
    with pytest.raises(ScenarioError) as err:
        parse_job(tmp_path / "bad.toml", text)
    lines = str(err.value).splitlines()
    assert any("bad.toml: pallet.type: must be one of EUR, GMA, custom" in x for x in lines)
    assert any(
        "bad.toml: box.mass_kg: -1 is outside the allowed range [0, 200]" in x for x in lines
    )


def test_carried_box_is_part_of_the_arm() -> None:
    """A sweep that clears a box with the bare tool hits it while carrying a box below A."""
    bare = Palletizer()
    loaded = Palletizer(payload=Payload((300.0, 300.0, 200.0), 0.0))
    # θ2 = 60°, θ3 = 270°: A at r = 2828 mm, z = 100 mm; the block's top is 150 mm below A.
    r = 750 + 2400 * math.cos(math.radians(330))
    block = Box("stack", (r / math.sqrt(2), r / math.sqrt(2), -300.0), (400.0, 400.0, 500.0))
    sweep = np.array([[t, 60.0, 270.0] for t in np.linspace(10, 80, 141)])
    without = CollisionChecker(bare, (block,), 20.0)
    with_box = CollisionChecker(loaded, (block,), 20.0)
    assert without.clearance(sweep).min() == pytest.approx(10.0, abs=0.5)  # 150 − 120 − 20
    assert with_box.clearance(sweep).min() == pytest.approx(-70.0, abs=0.5)  # 150 − 200 − 20
    assert with_box.closest_pair(sweep[70]) == ("payload", "stack")
    assert np.all(without.move_is_clear(sweep[:-1], sweep[1:]))
    assert not np.all(with_box.move_is_clear(sweep[:-1], sweep[1:]))


def test_a_transfer_that_clears_bare_is_replanned_with_the_box() -> None:
    import planner
    from planner.problem import PlanningProblem

    loaded = Palletizer(payload=Payload((300.0, 300.0, 200.0), 0.0))
    r = 750 + 2400 * math.cos(math.radians(330))
    block = Box("stack", (r / math.sqrt(2), r / math.sqrt(2), -300.0), (400.0, 400.0, 500.0))
    ends = {"start_deg": (10.0, 60.0, 270.0), "goal_deg": (80.0, 60.0, 270.0)}
    sweep = np.array([[t, 60.0, 270.0] for t in np.linspace(10, 80, 141)])
    assert CollisionChecker(Palletizer(), (block,), 20.0).clearance(sweep).min() >= 0
    with_box = CollisionChecker(loaded, (block,), 20.0)
    assert with_box.clearance(sweep).min() < 0  # the direct move is refused with the box
    carried = planner.plan(PlanningProblem(loaded, (block,), 20.0, **ends), "hmdp")
    assert carried.feasible  # re-planned round the block
    assert with_box.clearance(carried.path_deg).min() >= 0
    assert np.all(with_box.move_is_clear(carried.path_deg[:-1], carried.path_deg[1:]))
