"""Settings every test module shares.

pymavlink's `mavutil` speaks MAVLink 1 unless MAVLINK20 is set before it is
first imported; the tests that use it as an independent ground station need
MAVLink 2, whichever module imports it first.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
