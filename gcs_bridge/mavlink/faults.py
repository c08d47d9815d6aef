"""Fault assessment (SPEC section 4 step 1) from standard telemetry alone.

:func:`assess` maps a :class:`~gcs_bridge.mavlink.telemetry.Telemetry` snapshot
and the watchdog's link state to ``healthy | NF | AF(level)`` plus a remaining
range in metres. Every indication found is graded and the worst one wins (NF
over AF, then the higher level). The table is :class:`FaultTable`, a frozen
dataclass whose defaults reproduce what sitl_mock emits.

Mapping (defaults; Markdown, ready for the README):

| telemetry                                          | meaning                | assessment  |
|----------------------------------------------------|------------------------|-------------|
| no HEARTBEAT for `missed` × `interval_s` (3 × 1 s) | link lost / silent     | NF serious  |
| HEARTBEAT.system_status EMERGENCY 6                | lost control           | NF serious  |
| HEARTBEAT.system_status FLIGHT_TERMINATION 8       | terminated             | NF serious  |
| BATTERY_STATUS.charge_state FAILED 5 / UNHEALTHY 6 | battery dead           | NF serious  |
| BATTERY_STATUS.charge_state EMERGENCY 4            | battery emergency      | AF serious  |
| BATTERY_STATUS.charge_state CRITICAL 3             | battery critical       | AF moderate |
| BATTERY_STATUS.charge_state LOW 2                  | battery low            | AF minor    |
| system_status CRITICAL 5, charge OK or unknown     | failsafe, can navigate | AF moderate |
| anything else (STANDBY 3, ACTIVE 4, charge OK 1)   | healthy                | healthy     |

(AF moderate for a bare CRITICAL is `FaultTable.critical_level`.)

The worst row that applies wins. SYS_STATUS health bits (present and enabled
but not healthy: MOTOR_OUTPUTS for motor faults, BATTERY for battery faults)
are reported in `Assessment.subsystems_unhealthy` as the damaged subsystem;
they do not change the grade on their own (real autopilots flap sensor bits).
sitl_mock encodes the AF level in charge_state for motor faults too, with
system_status CRITICAL; its NF faults are EMERGENCY (heartbeat kept) or silence.

Remaining range: `BATTERY_STATUS.time_remaining × cruise_speed_mps` (the mock
sends `floor(range / cruise)`, default cruise 10 m/s); when time_remaining is
0 (= not provided) and `full_range_m` is set, `battery_remaining % ×
full_range_m`; otherwise unknown: infinite when healthy, 0 m for a faulty
vehicle that reports a battery (the conservative reading). NF gives 0 m.

Real autopilots:

- PX4 fills BATTERY_STATUS.charge_state from its battery warning level
  (LOW/CRITICAL/EMERGENCY as set by BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR),
  sends time_remaining when its estimator has one, reports a failed battery
  with charge_state FAILED/UNHEALTHY plus fault_bitmask, clears the SYS_STATUS
  BATTERY health bit on a battery fault, and uses MAV_STATE CRITICAL while a
  failsafe is active, EMERGENCY when it lost control (e.g. a motor failure it
  cannot compensate, or flight termination → FLIGHT_TERMINATION).
- ArduPilot (4.1+) sets charge_state LOW/CRITICAL at its BATT_LOW_* /
  BATT_CRT_* failsafe thresholds (it reports no EMERGENCY level, so AF serious
  is never inferred from it), fills time_remaining only when BATT_CAPACITY is
  known, and reports MAV_STATE CRITICAL while any failsafe is triggered;
  EMERGENCY is seldom sent, so an ArduPilot crash usually shows as CRITICAL
  followed by a disarm or a silent link, which the watchdog turns into NF.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from gcs_bridge.mavlink.codec import mavlink2
from gcs_bridge.mavlink.telemetry import Telemetry
from planners.model import FaultType, Level

_AF, _NF = FaultType.AF, FaultType.NF

_DEFAULT_CHARGE = MappingProxyType(
    {
        2: (_AF, Level.MINOR),  # LOW
        3: (_AF, Level.MODERATE),  # CRITICAL
        4: (_AF, Level.SERIOUS),  # EMERGENCY
        5: (_NF, Level.SERIOUS),  # FAILED
        6: (_NF, Level.SERIOUS),  # UNHEALTHY
    }
)


class Cause(enum.Enum):
    NONE = "none"
    LINK_LOST = "link lost"
    SYSTEM_STATUS = "system status"
    BATTERY = "battery"


@dataclass(frozen=True)
class FaultTable:
    """The documented, configurable telemetry → fault mapping (see module docstring)."""

    cruise_speed_mps: float = 10.0
    nf_system_states: frozenset[int] = frozenset(
        {mavlink2.MAV_STATE_EMERGENCY, mavlink2.MAV_STATE_FLIGHT_TERMINATION}
    )
    af_system_states: frozenset[int] = frozenset({mavlink2.MAV_STATE_CRITICAL})
    critical_level: Level = Level.MODERATE  # AF level of a CRITICAL state with no battery grade
    charge_states: Mapping[int, tuple[FaultType, Level]] = field(
        default_factory=lambda: _DEFAULT_CHARGE
    )
    link_loss: tuple[FaultType, Level] = (_NF, Level.SERIOUS)
    full_range_m: float | None = None  # fallback range at 100 % battery

    def __post_init__(self) -> None:
        if not self.cruise_speed_mps > 0:
            raise ValueError("cruise_speed_mps must be > 0")


@dataclass(frozen=True)
class Assessment:
    fault_type: FaultType | None  # None = healthy
    level: Level
    range_m: float  # remaining range; inf when unknown
    cause: Cause = Cause.NONE
    subsystems_unhealthy: int = 0  # SYS_STATUS bits present+enabled but unhealthy

    @property
    def healthy(self) -> bool:
        return self.fault_type is None


def _rank(grade: tuple[FaultType, Level]) -> tuple[int, int]:
    return (1 if grade[0] is _NF else 0, int(grade[1]))


def remaining_range(t: Telemetry, table: FaultTable) -> float:
    if t.battery.time_remaining_s is not None:
        return t.battery.time_remaining_s * table.cruise_speed_mps
    if table.full_range_m is not None and t.battery.remaining_pct is not None:
        return t.battery.remaining_pct / 100.0 * table.full_range_m
    return math.inf


def assess(t: Telemetry, link_lost: bool, table: FaultTable | None = None) -> Assessment:
    """Grade one snapshot; pure, so the same inputs always give the same answer."""
    table = table or FaultTable()
    grades: list[tuple[tuple[FaultType, Level], Cause]] = []
    if link_lost:
        grades.append((table.link_loss, Cause.LINK_LOST))
    status = t.system_status
    battery = table.charge_states.get(t.battery.charge_state)
    if battery is not None:
        grades.append((battery, Cause.BATTERY))
    if status in table.nf_system_states:
        grades.append(((_NF, Level.SERIOUS), Cause.SYSTEM_STATUS))
    elif status in table.af_system_states and battery is None:
        grades.append(((_AF, table.critical_level), Cause.SYSTEM_STATUS))
    bits = t.unhealthy_bits()
    if not grades:
        return Assessment(None, Level.HEALTHY, remaining_range(t, table), Cause.NONE, bits)
    (ftype, level), cause = max(grades, key=lambda g: _rank(g[0]))
    rng = 0.0 if ftype is _NF else remaining_range(t, table)
    if math.isinf(rng) and t.battery.remaining_pct is not None:
        # A faulty vehicle that reports a battery but no time left: MAVLink's 0
        # means "unknown" and the mock sends 0 below one cruise-second, so
        # assume nothing is left rather than an infinite range.
        rng = 0.0
    return Assessment(ftype, level, rng, cause, bits)
