"""The one place that imports pymavlink: MAVLink 2, common dialect.

``MAVLINK20`` must be set before pymavlink is imported, or mavutil starts in v1 and swaps its
encoder when it first sees a v2 frame (protocol note §1).
"""

import os

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import common as mav

__all__ = ["mav"]
