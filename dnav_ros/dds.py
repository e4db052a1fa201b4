"""Keep DDS traffic on this machine (docs/nodes.md).

Fast DDS multicasts discovery on every interface by default; shared-memory transport plus
localhost discovery keeps every packet local. These must be set before rclpy is imported,
in this process and in every subprocess it starts.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

DDS_ISOLATION = {
    "FASTDDS_BUILTIN_TRANSPORTS": "SHM",
    "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
}


def isolate_dds(env: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Set the isolation variables in ``env`` (default: this process) and return it."""
    env = os.environ if env is None else env
    env.update(DDS_ISOLATION)
    return env
