"""The drones one server flies: a :class:`~server.tool_runtime.ToolRuntime` per drone, by id.

Each drone keeps everything of its own: its tool context (observation source, drone link, plans, groundings),
its lease (one mission queue and one flight slot) and its worker threads, so missions on different drones run
at the same time and a mission never waits behind another drone's. What a fleet shares lives outside the
runtimes: the sky the drones reserve their paths in (``tools.navigation.sky``), built with the contexts.

One drone is the common case and behaves exactly as a single-drone server: every address may be left out.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from server.tool_runtime import ToolRuntime


def drone_facts(drone_id: str, *, online: bool, executing: bool, sky: dict[str, Any] | None,
                queue: list[str], running: str | None) -> dict[str, Any]:
    """A drone's facts as ``GET /drones`` and the dashboard show them: its current leg is its sky reservation
    while that is a path (the flight it was given, being flown)."""
    return {"id": drone_id, "online": online, "executing": executing,
            "leg": sky if sky and sky.get("kind") == "path" else None, "sky": sky, "queue": queue,
            "mission": running}


class UnknownDrone(LookupError):
    """A drone id this server does not fly, or no id where several drones could be meant."""


class Fleet:
    def __init__(self, runtimes: dict[str, ToolRuntime] | list[ToolRuntime]) -> None:
        items = runtimes.values() if isinstance(runtimes, dict) else runtimes
        self._runtimes: dict[str, ToolRuntime] = {r.drone_id: r for r in items}
        if not self._runtimes:
            raise ValueError("a fleet needs at least one drone")
        first = next(iter(self._runtimes.values()))
        if any(r.tools.keys() != first.tools.keys() for r in self._runtimes.values()):
            raise ValueError("every drone of a fleet serves the same tools")

    @property
    def ids(self) -> list[str]:
        return list(self._runtimes)

    @property
    def lead(self) -> ToolRuntime:
        """The first drone: what single-drone views (the tool list, a default camera) read."""
        return next(iter(self._runtimes.values()))

    def __len__(self) -> int:
        return len(self._runtimes)

    def __iter__(self) -> Iterator[ToolRuntime]:
        return iter(self._runtimes.values())

    def __contains__(self, drone_id: object) -> bool:
        return drone_id in self._runtimes

    def runtime(self, drone: str | None) -> ToolRuntime:
        """The runtime of ``drone``; ``None`` means the only drone, and is refused when there are several."""
        if drone is None:
            if len(self._runtimes) == 1:
                return self.lead
            raise UnknownDrone(f"this server flies {len(self)} drones ({', '.join(self.ids)}): name one with "
                               "'drone'")
        try:
            return self._runtimes[drone]
        except KeyError:
            raise UnknownDrone(f"unknown drone {drone!r}; this server flies {', '.join(self.ids)}") from None

    def executing(self) -> list[str]:
        return [r.drone_id for r in self if r.executing]

    def close(self) -> None:
        for r in self:
            r.close()

    def contexts(self) -> dict[str, Any]:
        return {r.drone_id: r.context for r in self}
