"""`python -m gcs_bridge.cli` is `uav-replan`."""

import sys

from gcs_bridge.cli import main

sys.exit(main())
