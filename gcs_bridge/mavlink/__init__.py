"""MAVLink side of the bridge: codec, link adapter, telemetry, fault assessment,
mission client, vehicle commands and mission files.

Importing this package switches pymavlink's ``mavutil`` (the connections of
``link``) to MAVLink 2 (``MAVLINK20=1``), once for every module of the
package: ``mavutil`` speaks MAVLink 1 until told otherwise, and MAVLink 1
cannot carry extension fields such as ``mission_type``. The codec imports the
MAVLink 2 dialect itself; MAV_* constants come from it, never typed again.

Layering (functional core, thin shell):

- ``codec``: pymavlink used purely as an encoder/decoder (no sockets).
- ``mission``, ``commands``, ``telemetry``, ``faults``: sans-IO cores that take
  ``(message, now)`` and hand back messages to send plus their next timer.
- ``link``: the only module that owns a connection (pymavlink ``mavutil``).
- ``files``: QGroundControl ``.plan`` and ``QGC WPL 110`` mission files.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
