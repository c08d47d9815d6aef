"""Mission files: QGroundControl ``.plan`` (JSON) and ``QGC WPL 110`` text.

In memory a mission is a tuple of :class:`MissionItem` exactly as
MISSION_ITEM_INT carries it (``_INT`` frames, x/y as int32) plus an optional
home (lat, lon, alt AMSL). Files hold the float frames QGroundControl writes
(GLOBAL 0, GLOBAL_RELATIVE_ALT 3, GLOBAL_TERRAIN_ALT 10), which map one to one
onto the ``_INT`` frames 5, 6, 11 that are uploaded.

Round trips are lossless: latitude/longitude are written with 7 decimals (the
1e-7 degree resolution of MISSION_ITEM_INT), params and altitude with the
shortest decimal that reads back as the same float32. Unset params (NaN) are
``null`` in ``.plan`` (QGroundControl's convention) and ``nan`` in WPL.

Conventions:

- ``.plan``: ``mission.version`` 2, ``SimpleItem`` items only (complex survey
  items must be converted in QGroundControl first), ``plannedHomePosition``
  holds the home; ``geoFence`` and ``rallyPoints`` are read as fence and
  rally items. A DO_JUMP names its target by ``doJumpId``.
- DO_JUMP targets: in memory the 0-based index in ``items``; in a WPL file with
  a home row and on ArduPilot one more (the home row counts).
- WPL: row 0 is home (QGroundControl and ArduPilot write it so; MAVProxy's
  ``wp save`` on ArduPilot too); rows 1.. are the items. Pass
  ``home_row=False`` for a file whose first row is already a mission item.

Local plane: :func:`waypoints_to_items` and :func:`items_to_waypoints` convert
between (x east, y north) metres and items through a scenario origin with
``planners.geo``; 1e-7 degrees is about 1 cm, so the round trip is within 1 cm.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from gcs_bridge.mavlink.codec import mavlink2
from gcs_bridge.mavlink.mission import MissionItem
from planners.geo import Origin, geodetic_to_local, local_to_geodetic

FILE_TO_INT_FRAME = {0: 5, 3: 6, 10: 11}
INT_TO_FILE_FRAME = {v: k for k, v in FILE_TO_INT_FRAME.items()}
GLOBAL_FILE_FRAMES = frozenset(FILE_TO_INT_FRAME)
LOCAL_FRAMES = frozenset({1, 4, 7, 8, 9, 20, 21})  # x/y in metres (× 1e4 in *_INT)
NAV_COMMANDS_WITH_POSITION = frozenset({16, 17, 18, 19, 21, 22, 31})

Home = tuple[float, float, float]


class MissionFileError(ValueError):
    """A mission file that cannot be read; the message names the file and the place."""


@dataclass(frozen=True)
class MissionFile:
    """A mission as a file holds it. DO_JUMP's param1 is the 0-based index of
    its target in `items` (PX4's seq); files and vehicles number otherwise,
    and the readers and writers convert. `fence` and `rally` are a plan's
    geofence and rally points as MAVLink items (mission types 1 and 2)."""

    items: tuple[MissionItem, ...]
    home: Home | None = None
    fence: tuple[MissionItem, ...] = ()
    rally: tuple[MissionItem, ...] = ()


DO_JUMP = int(mavlink2.MAV_CMD_DO_JUMP)


def shift_jumps(items: Sequence[MissionItem], by: int) -> tuple[MissionItem, ...]:
    """`items` with every DO_JUMP target moved by `by` (a home item added or removed)."""
    return tuple(
        replace(it, param1=it.param1 + by) if it.command == DO_JUMP else it for it in items
    )


# --- number formatting ------------------------------------------------------------


def _f32_out(v: float) -> float | None:
    """The shortest decimal that reads back as the same float32; None for NaN."""
    if math.isnan(v):
        return None
    return float(str(np.float32(v)))


def _f32_text(v: float) -> str:
    return "nan" if math.isnan(v) else str(np.float32(v))


def _xy_out(item: MissionItem) -> tuple[float, float]:
    if item.is_global:
        return float(f"{item.x / 1e7:.7f}"), float(f"{item.y / 1e7:.7f}")
    if item.frame in LOCAL_FRAMES:
        return float(f"{item.x / 1e4:.4f}"), float(f"{item.y / 1e4:.4f}")
    return float(item.x), float(item.y)


def _xy_in(frame_int: int, a: float, b: float) -> tuple[int, int]:
    if math.isnan(a) or math.isnan(b):
        return 0, 0
    if frame_int in FILE_TO_INT_FRAME.values() or frame_int in GLOBAL_FILE_FRAMES:
        return round(a * 1e7), round(b * 1e7)
    if frame_int in LOCAL_FRAMES:
        return round(a * 1e4), round(b * 1e4)
    return round(a), round(b)


def _item_from_file(
    frame: int, command: int, params: Sequence[float], auto: bool, current: bool = False
) -> MissionItem:
    iframe = FILE_TO_INT_FRAME.get(frame, frame)
    x, y = _xy_in(iframe, params[4], params[5])
    return MissionItem(
        command=command,
        frame=iframe,
        param1=params[0],
        param2=params[1],
        param3=params[2],
        param4=params[3],
        x=x,
        y=y,
        z=params[6],
        autocontinue=auto,
        current=current,
    )


# --- .plan --------------------------------------------------------------------------


def _num(v: Any, where: str) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise MissionFileError(f"{where}: expected a number or null, got {v!r}")
    return float(v)


def read_plan(text: str, source: str = "<plan>") -> MissionFile:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{source}: not JSON: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise MissionFileError(f"{source}: not a QGroundControl plan (fileType != 'Plan')")
    mission = doc.get("mission")
    if not isinstance(mission, dict) or mission.get("version") != 2:
        raise MissionFileError(f"{source}: mission.version must be 2")
    raw_items = mission.get("items")
    if not isinstance(raw_items, list):
        raise MissionFileError(f"{source}: mission.items must be a list")
    items: list[MissionItem] = []
    jump_ids: dict[int, int] = {}  # doJumpId -> index
    for i, it in enumerate(raw_items):
        where = f"{source}: mission.items[{i}]"
        if not isinstance(it, dict) or it.get("type") != "SimpleItem":
            kind = it.get("type") if isinstance(it, dict) else type(it).__name__
            raise MissionFileError(f"{where}: unsupported item type {kind!r} (SimpleItem only)")
        params = it.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise MissionFileError(f"{where}: params must be a list of 7")
        try:
            frame, command = int(it["frame"]), int(it["command"])
        except (KeyError, TypeError, ValueError) as exc:
            raise MissionFileError(f"{where}: frame and command must be integers") from exc
        values = [_num(p, f"{where}.params[{k}]") for k, p in enumerate(params)]
        try:
            auto = bool(it.get("autoContinue", True))
            items.append(_item_from_file(frame, command, values, auto))
        except ValueError as exc:
            raise MissionFileError(f"{where}: {exc}") from exc
        jump_id = it.get("doJumpId", i + 1)
        if not isinstance(jump_id, int) or jump_id in jump_ids:
            raise MissionFileError(f"{where}.doJumpId: must be a whole number of its own")
        jump_ids[jump_id] = i
    # QGroundControl's rule (MissionController::_loadJsonMissionFileV2): a
    # DO_JUMP's param1 in a plan names its target's doJumpId.
    for i, it in enumerate(items):
        if it.command == DO_JUMP:
            target = jump_ids.get(round(it.param1))
            if target is None:
                raise MissionFileError(f"{source}: mission.items[{i}]: DO_JUMP to doJumpId "
                                       f"{it.param1:g}, which no item has")
            items[i] = replace(it, param1=float(target))
    home = mission.get("plannedHomePosition")
    home_t: Home | None = None
    if isinstance(home, list) and len(home) == 3 and all(isinstance(h, int | float) for h in home):
        home_t = (float(home[0]), float(home[1]), float(home[2]))
    return MissionFile(tuple(items), home_t, _read_fence(doc, source), _read_rally(doc, source))


def _latlon(v: Any, where: str) -> tuple[int, int]:
    if not (isinstance(v, list) and len(v) >= 2 and all(isinstance(c, int | float) for c in v[:2])):
        raise MissionFileError(f"{where}: expected [latitude, longitude]")
    return round(v[0] * 1e7), round(v[1] * 1e7)


def _read_fence(doc: dict[str, Any], source: str) -> tuple[MissionItem, ...]:
    """QGroundControl's geoFence (polygons of vertices, circles) as the MAVLink
    fence items it uploads: one NAV_FENCE_POLYGON_VERTEX_* per vertex with the
    vertex count in param1, one NAV_FENCE_CIRCLE_* per circle with its radius."""
    fence = doc.get("geoFence") or {}
    if not isinstance(fence, dict):
        raise MissionFileError(f"{source}: geoFence must be an object")
    out: list[MissionItem] = []
    for k, poly in enumerate(fence.get("polygons") or []):
        where = f"{source}: geoFence.polygons[{k}]"
        vertices = poly.get("polygon") if isinstance(poly, dict) else None
        if not isinstance(vertices, list) or len(vertices) < 3:
            raise MissionFileError(f"{where}.polygon: at least 3 vertices")
        command = 5001 if poly.get("inclusion", True) else 5002  # ..._INCLUSION / _EXCLUSION
        for j, v in enumerate(vertices):
            x, y = _latlon(v, f"{where}.polygon[{j}]")
            out.append(MissionItem(command=command, frame=5, param1=len(vertices), x=x, y=y))
    for k, circle in enumerate(fence.get("circles") or []):
        where = f"{source}: geoFence.circles[{k}]"
        c = circle.get("circle") if isinstance(circle, dict) else None
        if not isinstance(c, dict) or not isinstance(c.get("radius"), int | float):
            raise MissionFileError(f"{where}.circle: expected center and radius")
        x, y = _latlon(c.get("center"), f"{where}.circle.center")
        command = 5003 if circle.get("inclusion", True) else 5004
        out.append(MissionItem(command=command, frame=5, param1=float(c["radius"]), x=x, y=y))
    return tuple(out)


def _read_rally(doc: dict[str, Any], source: str) -> tuple[MissionItem, ...]:
    rally = doc.get("rallyPoints") or {}
    if not isinstance(rally, dict):
        raise MissionFileError(f"{source}: rallyPoints must be an object")
    out = []
    for k, point in enumerate(rally.get("points") or []):
        where = f"{source}: rallyPoints.points[{k}]"
        x, y = _latlon(point, where)
        alt = point[2] if len(point) > 2 and isinstance(point[2], int | float) else 0.0
        out.append(MissionItem(command=5100, frame=6, x=x, y=y, z=float(alt)))  # NAV_RALLY_POINT
    return tuple(out)


def write_plan(
    mission: MissionFile,
    *,
    firmware_type: int = 12,
    vehicle_type: int = 2,
    cruise_speed_mps: float | None = None,
) -> str:
    """A ``.plan`` document; firmware 12 = PX4, 3 = ArduPilot; vehicle 2 = quadrotor.

    `cruise_speed_mps` is the speed the mission is flown at; QGroundControl
    reads it as `hoverSpeed` for multirotors and `cruiseSpeed` for planes (its
    time and distance estimates); without it, QGroundControl's defaults."""
    items = []
    for i, it in enumerate(shift_jumps(mission.items, 1)):  # index -> doJumpId (i + 1)
        lat, lon = _xy_out(it)
        items.append(
            {
                "autoContinue": it.autocontinue,
                "command": it.command,
                "doJumpId": i + 1,
                "frame": INT_TO_FILE_FRAME.get(it.frame, it.frame),
                "params": [*(_f32_out(p) for p in it.params), lat, lon, _f32_out(it.z)],
                "type": "SimpleItem",
            }
        )
    home = mission.home or _guess_home(mission.items)
    doc = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "uav-replan",
        "mission": {
            "version": 2,
            "firmwareType": firmware_type,
            "vehicleType": vehicle_type,
            "cruiseSpeed": 15 if cruise_speed_mps is None else cruise_speed_mps,
            "hoverSpeed": 5 if cruise_speed_mps is None else cruise_speed_mps,
            "plannedHomePosition": list(home),
            "items": items,
        },
        "geoFence": _write_fence(mission.fence),
        "rallyPoints": {"version": 2, "points": [
            [*_xy_out(r), _f32_out(r.z)] for r in mission.rally
        ]},
    }
    return json.dumps(doc, indent=2) + "\n"


def _write_fence(fence: Sequence[MissionItem]) -> dict[str, Any]:
    polygons: list[dict[str, Any]] = []
    circles: list[dict[str, Any]] = []
    k = 0
    while k < len(fence):
        it = fence[k]
        if it.command in (5003, 5004):
            circles.append({"circle": {"center": list(_xy_out(it)), "radius": it.param1},
                            "inclusion": it.command == 5003, "version": 1})
            k += 1
            continue
        n = max(1, round(it.param1))  # a polygon's vertices, each carrying the count
        polygons.append({"inclusion": it.command == 5001, "version": 1,
                         "polygon": [list(_xy_out(v)) for v in fence[k:k + n]]})
        k += n
    return {"version": 2, "circles": circles, "polygons": polygons}


def _guess_home(items: Sequence[MissionItem]) -> Home:
    for it in items:
        if it.is_global:
            return (float(f"{it.lat:.7f}"), float(f"{it.lon:.7f}"), 0.0)
    return (0.0, 0.0, 0.0)


# --- QGC WPL 110 ----------------------------------------------------------------------

WPL_HEADER = "QGC WPL 110"


def read_wpl(text: str, source: str = "<wpl>", *, home_row: bool = True) -> MissionFile:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines or not lines[0].strip().startswith(WPL_HEADER):
        raise MissionFileError(f"{source}: first line must be '{WPL_HEADER}'")
    rows: list[MissionItem] = []
    for n, line in enumerate(lines[1:], start=2):
        cols = line.strip().split("\t") if "\t" in line else line.split()
        if len(cols) != 12:
            raise MissionFileError(f"{source}:{n}: expected 12 columns, got {len(cols)}")
        try:
            idx, current, frame, command = (int(c) for c in cols[:4])
            values = [float(c) for c in cols[4:11]]
            auto = bool(int(cols[11]))
        except ValueError as exc:
            raise MissionFileError(f"{source}:{n}: {exc}") from exc
        if idx != len(rows):
            raise MissionFileError(f"{source}:{n}: index {idx}, expected {len(rows)}")
        try:
            rows.append(_item_from_file(frame, command, values, auto, bool(current)))
        except ValueError as exc:
            raise MissionFileError(f"{source}:{n}: {exc}") from exc
    if home_row and rows:
        h = rows[0]
        home = (float(f"{h.lat:.7f}"), float(f"{h.lon:.7f}"), h.z)
        return MissionFile(shift_jumps(rows[1:], -1), home)  # jumps count the home row
    return MissionFile(tuple(rows))


def write_wpl(mission: MissionFile, *, home_row: bool = True) -> str:
    rows: list[MissionItem] = []
    if home_row:
        lat, lon, alt = mission.home or _guess_home(mission.items)
        rows.append(
            MissionItem(
                command=mavlink2.MAV_CMD_NAV_WAYPOINT,
                frame=5,
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                z=alt,
                current=True,
            )
        )
    rows.extend(shift_jumps(mission.items, 1) if home_row else mission.items)
    out = [WPL_HEADER]
    for i, it in enumerate(rows):
        x, y = _xy_out(it)
        if it.is_global:
            xs, ys = f"{x:.7f}", f"{y:.7f}"
        elif it.frame in LOCAL_FRAMES:
            xs, ys = f"{x:.4f}", f"{y:.4f}"
        else:
            xs, ys = str(int(x)), str(int(y))
        cols = [
            str(i),
            str(int(it.current)),
            str(INT_TO_FILE_FRAME.get(it.frame, it.frame)),
            str(it.command),
            *(_f32_text(p) for p in it.params),
            xs,
            ys,
            _f32_text(it.z),
            str(int(it.autocontinue)),
        ]
        out.append("\t".join(cols))
    return "\n".join(out) + "\n"


# --- by path -------------------------------------------------------------------------


def load(path: str | Path) -> MissionFile:
    """Read a ``.plan`` or WPL file, told apart by content, not by extension."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{p}: cannot read: {exc}") from exc
    if text.lstrip().startswith(WPL_HEADER):
        return read_wpl(text, str(p))
    return read_plan(text, str(p))


def save(mission: MissionFile, path: str | Path, *, cruise_speed_mps: float | None = None) -> None:
    """Write by extension: ``.plan`` is JSON, anything else (``.waypoints``, ``.txt``) WPL
    (which has no place for a speed)."""
    p = Path(path)
    if p.suffix.lower() == ".plan":
        text = write_plan(mission, cruise_speed_mps=cruise_speed_mps)
    else:
        text = write_wpl(mission)
    p.write_text(text, encoding="utf-8")


# --- autopilot conventions ----------------------------------------------------------

def home_item(home: Home) -> MissionItem:
    return MissionItem(
        command=mavlink2.MAV_CMD_NAV_WAYPOINT,
        frame=5,
        x=round(home[0] * 1e7),
        y=round(home[1] * 1e7),
        z=home[2],
    )


def to_vehicle(mission: MissionFile, autopilot: int | None) -> tuple[MissionItem, ...]:
    """Items as uploaded: ArduPilot's seq 0 is home, so the home goes first
    there and every DO_JUMP target moves by one (QGroundControl's
    PlanManager::writeMissionItems does the same the other way for PX4)."""
    if autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
        home = home_item(mission.home or _guess_home(mission.items))
        return (home, *shift_jumps(mission.items, 1))
    return mission.items


def from_vehicle(items: Sequence[MissionItem], autopilot: int | None) -> MissionFile:
    """A downloaded mission as a file: ArduPilot's item 0 becomes the home."""
    if autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA and items:
        h = items[0]
        home = (float(f"{h.lat:.7f}"), float(f"{h.lon:.7f}"), h.z)
        return MissionFile(shift_jumps(items[1:], -1), home)
    return MissionFile(tuple(items))


# --- local plane ------------------------------------------------------------------------


def waypoints_to_items(
    points: Sequence[tuple[float, float]],
    origin: Origin,
    altitude_m: float,
    *,
    frame: int = mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    acceptance_radius_m: float = 0.0,
) -> list[MissionItem]:
    """NAV_WAYPOINT items for local-plane points (x east, y north, metres)."""
    out = []
    for x, y in points:
        lat, lon = local_to_geodetic(x, y, origin)
        out.append(
            MissionItem(
                command=mavlink2.MAV_CMD_NAV_WAYPOINT,
                frame=frame,
                param2=acceptance_radius_m,
                param4=math.nan,
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                z=altitude_m,
            )
        )
    return out


def items_to_waypoints(
    items: Sequence[MissionItem], origin: Origin
) -> list[tuple[float, float, float]]:
    """(x, y, z) of every positional navigation item with a global frame."""
    out = []
    for it in items:
        if it.is_global and it.command in NAV_COMMANDS_WITH_POSITION:
            x, y = geodetic_to_local(it.lat, it.lon, origin)
            out.append((x, y, it.z))
    return out
