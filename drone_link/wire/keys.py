"""Versioned zenoh key expressions of one drone's link.

    ad/v2/<drone_id>/ref              ground → onboard   reference stream (100 Hz, newest wins)
    ad/v2/<drone_id>/state            onboard → ground   vehicle state (every control step, 100 Hz)
    ad/v2/<drone_id>/events           onboard → ground   watchdog transitions, command outcomes, rejections
    ad/v2/<drone_id>/cmd/<name>       queryable (onboard): takeoff, land, hold, abort, resume, path
    ad/v2/<drone_id>/info             queryable (onboard): geofence, clock, link counters (JSON)
    ad/v2/<drone_id>/alive/ground     liveliness token of the ground side
    ad/v2/<drone_id>/alive/onboard    liveliness token of the onboard node
    ad/v2/<drone_id>/fpv              onboard → ground   the drone's camera frames (sensors/fpv_stream.py)
    ad/v2/<drone_id>/mocap/<body>     ground → onboard   motion-capture poses for the vehicle (sensors/zenoh_pose.py)

The version segment changes only with an incompatible wire format (see ``messages.WIRE_VERSION``), so two
generations can share one zenoh network without reading each other's bytes.
"""

from __future__ import annotations

import re

from drone_link.wire.messages import Command

PREFIX = "ad/v2"
# the queryable names, from the wire's Command codes
COMMANDS = tuple(c.label for c in Command if c is not Command.NONE)
COMMAND_BY_NAME = {c.label: c for c in Command if c is not Command.NONE}

_ID_RE = re.compile(r"^[A-Za-z0-9_\-]{1,32}$")


class DroneIdError(ValueError):
    """A drone id that cannot be one chunk of a key expression."""


def check_drone_id(drone_id: str) -> str:
    if not isinstance(drone_id, str) or not _ID_RE.match(drone_id):
        raise DroneIdError(
            f"drone id {drone_id!r} is not valid: use 1-32 characters from A-Z a-z 0-9 _ - (e.g. 'sim0')")
    return drone_id


class Keys:
    """All key expressions of one drone (strings, ready for zenoh)."""

    def __init__(self, drone_id: str) -> None:
        self.drone_id = check_drone_id(drone_id)
        base = f"{PREFIX}/{drone_id}"
        self.base = base
        self.ref = f"{base}/ref"
        self.state = f"{base}/state"
        self.events = f"{base}/events"
        self.cmd_any = f"{base}/cmd/*"
        self.info = f"{base}/info"
        self.alive_ground = f"{base}/alive/ground"
        self.alive_onboard = f"{base}/alive/onboard"
        self.fpv = f"{base}/fpv"
        self.mocap_any = f"{base}/mocap/*"

    def mocap(self, body: str) -> str:
        return f"{self.base}/mocap/{body}"

    def cmd(self, name: str) -> str:
        return f"{self.base}/cmd/{name}"

    def command_name(self, key: str) -> str:
        """The <name> of ``<base>/cmd/<name>`` ('' when the key is not a command key of this drone)."""
        prefix = self.base + "/cmd/"
        return key[len(prefix):] if key.startswith(prefix) else ""
