"""Drive profile and commissioning records: facts of the fact sheet, word order and sign,
scaling, bindings, and one-line errors naming the file and the field."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.base import ConfigurationError
from drivers.profile import (
    AxisScale,
    bind,
    builtin_profile_path,
    emulator_commissioning_path,
    load_binding,
    load_commissioning,
    load_profile,
)

PROFILE = load_profile()


def test_builtin_profile_holds_the_fact_sheet_facts() -> None:
    fb = PROFILE.item("feedback_position")
    assert (fb.address, fb.signed, fb.writable) == (0x1006, True, False)
    assert PROFILE.item("position_deviation").address == 0x1008
    assert PROFILE.item("comm_cont").writable and not PROFILE.item("comm_out").writable
    assert PROFILE.t2_s(38400) == pytest.approx(0.005) and PROFILE.t2_s(115200) == 0.0017
    assert PROFILE.timeout_s == pytest.approx(0.1)
    assert PROFILE.high_word_first and PROFILE.max_items_read == 45
    assert not any(s.confirmed for s in PROFILE.signals.values())
    assert not PROFILE.immediate.confirmed
    assert list(PROFILE.stations) == list(range(1, 32))


@pytest.mark.parametrize(
    ("value", "signed", "words"),
    [
        (100000, True, [0x0001, 0x86A0]),  # feedback position example
        (-100000, True, [0xFFFE, 0x7960]),  # two's complement example
        (200000, True, [0x0003, 0x0D40]),  # PA2_19 write example
        (-200000, True, [0xFFFC, 0xF2C0]),  # the value the manual mislabels -20000
        (0xFFFF, False, [0x0000, 0xFFFF]),
    ],
)
def test_item_encoding_matches_the_manual(value: int, signed: bool, words: list[int]) -> None:
    assert PROFILE.encode_item(value, signed) == words
    assert PROFILE.decode_items(words, signed) == [value]


@given(st.lists(st.integers(-(2**31), 2**31 - 1), min_size=1, max_size=45))
def test_signed_items_round_trip(values: list[int]) -> None:
    registers = [w for v in values for w in PROFILE.encode_item(v, True)]
    assert all(0 <= w <= 0xFFFF for w in registers)
    assert PROFILE.decode_items(registers, True) == values


def test_low_word_first_profile_swaps_the_words(tmp_path: Path) -> None:
    text = builtin_profile_path().read_text().replace('"high_first"', '"low_first"')
    path = tmp_path / "low.toml"
    path.write_text(text)
    low = load_profile(path)
    assert low.encode_item(-100000, True) == [0x7960, 0xFFFE]
    assert low.decode_items([0x7960, 0xFFFE], True) == [-100000]


@given(
    angle_deg=st.floats(-720.0, 720.0),
    gear=st.floats(1.0, 200.0),
    units_per_rev=st.integers(100, 1_048_576),
    sign=st.sampled_from([1, -1]),
    zero=st.integers(-1_000_000, 1_000_000),
)
def test_scale_round_trips_within_half_a_unit(
    angle_deg: float, gear: float, units_per_rev: int, sign: int, zero: int
) -> None:
    axis = AxisScale("J", 1, gear, units_per_rev, sign, zero)
    units = axis.to_units(angle_deg)
    assert abs(axis.to_deg(units) - angle_deg) <= 0.5 / axis.units_per_deg + 1e-9
    assert (units - zero) * sign * angle_deg >= 0  # direction follows the sign


def test_scale_refuses_positions_beyond_the_drive_range() -> None:
    axis = AxisScale("J1", 1, 1e6, 100_000_000, 1, 0)
    with pytest.raises(ValueError, match="beyond"):
        axis.to_units(10.0)


def test_emulator_commissioning_binds_every_role() -> None:
    binding = load_binding(None, emulator_commissioning_path())
    assert binding.unbound() == []
    binding.require_motion_ready()
    assert binding.signals["servo_on"].mask == 1 and binding.signals["alarm"].bit == 2
    assert [a.station for a in binding.commissioning.axes] == [1, 2, 3]
    assert binding.commissioning.axes[0].units_per_deg == pytest.approx(1000.0)


def test_emulator_is_the_name_of_the_built_in_commissioning() -> None:
    by_name = load_binding(None, Path("emulator"))
    assert by_name.commissioning.path == emulator_commissioning_path()
    assert by_name.unbound() == []


def test_without_commissioning_motion_is_refused_in_one_line() -> None:
    binding = bind(PROFILE, load_commissioning(None, PROFILE))
    with pytest.raises(ConfigurationError) as info:
        binding.require_motion_ready()
    message = str(info.value)
    assert "\n" not in message
    for role in ("servo_on", "start", "alarm_reset", "ready", "in_position", "alarm"):
        assert role in message
    assert "immediate_value" in message


def test_partial_commissioning_names_only_the_missing_roles(tmp_path: Path) -> None:
    text = emulator_commissioning_path().read_text().replace("start = { cont = 10 }\n", "")
    path = tmp_path / "partial.toml"
    path.write_text(text)
    binding = load_binding(None, path)
    assert binding.unbound() == ["start"]


COMMISSIONING = emulator_commissioning_path().read_text()


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ("servo_on = { cont = 9 }", "servo_on = { out = 9 }", r"signals\.servo_on: must be a CONT"),
        (
            "servo_on = { cont = 9 }",
            "servo_on = { cont = 30 }",
            r"signals\.servo_on\.cont: .*\[9, 24\]",
        ),
        ("start = { cont = 10 }", "start = { cont = 9 }", "CONT9 is already bound to servo_on"),
        ("[signals]", "[signals]\njog = { cont = 20 }", "signals.jog: unknown role"),
        ('alarm = { out = 8, active = "high" }', 'alarm = { out = 8, active = "up" }', "active"),
        ("station = 2", "station = 40", r"axes\[1\]\.station: .*\[1, 31\]"),
        ("station = 3", "station = 2", "each axis needs its own station"),
        ("gear_ratio = 100.0", "gear_ratio = 0.0", r"axes\[0\]\.gear_ratio"),
        ("sign = 1", "sign = 0", r"axes\[0\]\.sign: must be 1 or -1"),
        ("timeout_s = 0.5", "timeout_s = 20.0", r"watchdog\.timeout_s: .*\[0\.01, 9\.99\]"),
        ("position = 0x5101", "position = 0x15101", r"immediate_value\.position"),
        ("[[axes]]", "[[axes]]\n[[axes]", "not valid TOML"),
    ],
)
def test_bad_commissioning_is_one_line_naming_file_and_field(
    tmp_path: Path, old: str, new: str, match: str
) -> None:
    assert old in COMMISSIONING
    path = tmp_path / "site.toml"
    path.write_text(COMMISSIONING.replace(old, new, 1))
    with pytest.raises(ConfigurationError, match=match) as info:
        load_binding(None, path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ('word_order = "high_first"', 'word_order = "middle"', "addressing.word_order"),
        ("address = 0x1006", "address = 0x11006", r"items\.feedback_position\.address"),
        ("[items.feedback_position]", "[items.feedback_positio]", "items.feedback_position"),
        ("baudrate = 38400", 'baudrate = "fast"', "serial.baudrate"),
    ],
)
def test_bad_profile_is_one_line(tmp_path: Path, old: str, new: str, match: str) -> None:
    text = builtin_profile_path().read_text()
    assert old in text
    path = tmp_path / "drive.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigurationError, match=match):
        load_profile(path)


def test_missing_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigurationError, match="commissioning file not found"):
        load_binding(None, tmp_path / "nope.toml")


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (("--start-deg", "1,2"), "--start-deg '1,2': give 3 comma-separated angles"),
        (("--fault-exception", "300"), r"--fault-exception 300 outside \[1, 127\]"),
        (("--fault-following-error", "9"), r"--fault-following-error 9: not an emulated station"),
        (("--serial", "/dev/null", "--baud", "12345"), r"--baud 12345: the drive supports 9600"),
    ],
)
def test_servo_sim_bad_options_are_one_line(twin_cli, args: tuple[str, ...], match: str) -> None:
    result = twin_cli("servo-sim", "--port", "0", *args, timeout_s=30)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert re.search(match, result.stderr) and len(result.stderr.strip().splitlines()) == 1


def test_servo_sim_reports_a_bad_commissioning_file_in_one_line(tmp_path: Path, twin_cli) -> None:
    path = tmp_path / "site.toml"
    path.write_text(COMMISSIONING.replace("sign = 1", "sign = 0", 1))
    result = twin_cli("servo-sim", "--port", "0", "--commissioning", str(path), timeout_s=30)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "axes[0].sign" in lines[0]
