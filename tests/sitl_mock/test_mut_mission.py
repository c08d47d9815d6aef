"""The mock's PX4 item rules and C conversions, case by case (found by mutation testing).

Expected values are C's (x86) conversions and PX4's item checks as the module
docstring of sitl_mock.mission states them, worked out by hand.
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mav

from sitl_mock.mission import MissionItem, _c_int, _flag, _round, _yaw_deg, check_item


@pytest.mark.parametrize(
    ("value", "bits", "signed", "expected"),
    [
        (3.7, 16, True, 3), (-3.7, 16, True, -3), (32767.0, 16, True, 32767),
        (32768.0, 16, True, -32768), (40000.0, 16, True, -25536), (65535.0, 16, False, 65535),
        (65536.0, 16, False, 0), (-1.0, 16, False, 65535), (2**31 - 1, 32, True, 2**31 - 1),
        (3e9, 32, False, 2**31), (3e9, 32, True, -(2**31)), (math.nan, 32, True, -(2**31)),
        (math.inf, 32, False, 2**31), (math.nan, 16, False, 0), (5.0, 32, True, 5),
        (-5.0, 32, True, -5), (2.0**30, 32, True, 2**30),
    ],
)
def test_c_int(value: float, bits: int, signed: bool, expected: int) -> None:
    assert _c_int(value, bits, signed) == expected


@pytest.mark.parametrize(
    ("value", "expected"),
    [(0.5, 1), (2.5, 3), (-2.5, -3), (-0.4, 0), (-0.5, -1), (-1.6, -2), (0.0, 0), (1.49, 1),
     (3e9, 2**31 - 1), (-3e9, -(2**31)), (2**31 - 1, 2**31 - 1), (-(2**31), -(2**31)),
     (math.nan, 0), (math.inf, 0)],
)
def test_round_is_cs_half_away_from_zero_saturated(value: float, expected: int) -> None:
    assert _round(value) == expected


def test_flag_and_yaw() -> None:
    assert (_flag(0.0), _flag(-1.0), _flag(0.1)) == (0.0, 0.0, 1.0)
    assert _yaw_deg(90.0) == pytest.approx(90.0, abs=1e-4)
    assert _yaw_deg(-90.0) == pytest.approx(270.0, abs=1e-4)
    assert _yaw_deg(450.0) == pytest.approx(90.0, abs=1e-4)
    assert _yaw_deg(810.0) == pytest.approx(90.0, abs=1e-4)
    assert _yaw_deg(0.0) == 0.0
    assert math.isnan(_yaw_deg(math.inf))


def item(command: int = 16, frame: int = 6, **kw: float) -> MissionItem:
    return MissionItem(seq=0, frame=frame, command=command, **kw)  # type: ignore[arg-type]


U, P1, ERR = mav.MAV_MISSION_UNSUPPORTED, mav.MAV_MISSION_INVALID_PARAM1, mav.MAV_MISSION_ERROR


@pytest.mark.parametrize(
    ("it", "mission_type", "int_mode", "result", "reason"),
    [
        (item(9999), 0, True, U, "UNSUPPORTED"),
        (item(80, param1=5.0), 0, True, P1, "bad ROI mode"),
        (item(80, param1=float(mav.MAV_ROI_LOCATION)), 0, True, None, None),
        (item(9999, frame=2), 0, True, U, "UNSUPPORTED"),
        (item(201, frame=2, param1=float(mav.MAV_ROI_LOCATION)), 0, True, P1, "bad ROI mode"),
        (item(201, frame=2, param1=float(mav.MAV_ROI_WPNEXT)), 0, True, None, None),
        (item(16, frame=6), 0, False, mav.MAV_MISSION_UNSUPPORTED_FRAME, "frame 6 unsupported"),
        (item(16, frame=3), 0, False, None, None),
        (item(5100), 0, True, ERR, "fence/rally item"),
        (item(16), 1, True, U, "not a fence item"),
        (item(5001, param1=2.0), 1, True, ERR, "polygon < 3 vertices"),
        (item(5001, param1=2.6), 1, True, None, None),  # 2.6 + 0.5 truncates to 3
        (item(5001, param1=3.0), 1, True, None, None),
        (item(16), 2, True, U, "not a rally point"),
        (item(x=900_000_000, y=1_800_000_000), 0, True, None, None),
        (item(x=-900_000_000, y=-1_800_000_000), 0, True, None, None),
        (item(x=900_000_001), 0, True, mav.MAV_MISSION_INVALID_PARAM5_X, "bad latitude"),
        (item(x=-900_000_001), 0, True, mav.MAV_MISSION_INVALID_PARAM5_X, "bad latitude"),
        (item(y=1_800_000_001), 0, True, mav.MAV_MISSION_INVALID_PARAM6_Y, "bad longitude"),
        (item(y=-1_800_000_001), 0, True, mav.MAV_MISSION_INVALID_PARAM6_Y, "bad longitude"),
        (item(z=math.inf), 0, True, mav.MAV_MISSION_INVALID_PARAM7, "bad altitude"),
    ],
)
def test_check_item(it: MissionItem, mission_type: int, int_mode: bool, result: int | None,
                    reason: str | None) -> None:
    got = check_item(it, mission_type, int_mode=int_mode)
    pair = None if got is None else (got.result, got.reason)
    assert pair == (None if result is None else (result, reason))


def test_check_item_defaults_to_an_int_mode_mission() -> None:
    assert check_item(item(16, frame=6)) is None  # frame 6 only exists in int mode
    assert check_item(item(5100)) is not None  # a rally point refused in a mission
