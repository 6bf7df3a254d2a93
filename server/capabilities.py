"""What the server reads of a tool context, one capability per protocol.

The server serves whatever context it is handed: ``tools.context.ToolContext`` offers all of this, while the
fakes the server's tests use offer only parts (no cameras, no observation ids, no drone link). So each
capability the server uses is its own runtime-checkable protocol, and the server asks ``isinstance(ctx, X)``
for the one it needs and does without it otherwise.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    from drone_link.drone import LinkEvent
    from tools.schemas import DroneState
    from world.camera import PinholeCamera
    from world.scene import Scene


@runtime_checkable
class Closable(Protocol):
    """Holds resources (a simulated drone's threads, a link session) that ``close`` releases."""

    def close(self) -> None: ...


@runtime_checkable
class ReportsDroneState(Protocol):
    def drone_state(self) -> DroneState: ...


@runtime_checkable
class RendersViews(Protocol):
    """PNG bytes of a view ('fpv' | 'top') of the latest observation."""

    def view_png(self, view: str) -> bytes: ...


@runtime_checkable
class ObservesWithIds(Protocol):
    """``observe(refresh=False)`` -> (observation id, observation with ``fpv_rgb`` / ``top_rgb`` images): the
    latest observation and its id under one lock, without taking a new one."""

    def observe(self, refresh: bool = True) -> tuple[str, Any]: ...


@runtime_checkable
class CalibratedCameras(Protocol):
    """The calibration of a view's camera in the latest observation (raises when there is none yet)."""

    def camera(self, view: str) -> PinholeCamera: ...


@runtime_checkable
class FlyableBox(Protocol):
    """The arena's horizontal bounds [m] (``world.scene.Arena`` is one)."""

    xmin: float
    xmax: float
    ymin: float
    ymax: float


@runtime_checkable
class HasArena(Protocol):
    arena: Any  # a FlyableBox where the context knows its arena


@runtime_checkable
class LinkEventSource(Protocol):
    """The onboard link's events (watchdog transitions, failsafe): ``subscribe_events(cb)`` -> unsubscribe."""

    def subscribe_events(self, cb: Callable[[LinkEvent], None]) -> Callable[[], None]: ...


@runtime_checkable
class HasDrone(Protocol):
    drone: Any  # a LinkEventSource where the drone sits behind an onboard link


@runtime_checkable
class InFleetSky(Protocol):
    """A fleet drone's context: the ``tools.navigation.sky.Sky`` it reserves its paths in (None alone)."""

    sky: Any


@runtime_checkable
class HasScene(Protocol):
    """A simulated world's scene, for the pictures in a report (never read back by the tools)."""

    scene: Scene | None


def close_context(ctx: Any) -> None:
    """Close ``ctx`` when it holds resources; a context without any needs nothing."""
    if isinstance(ctx, Closable):
        ctx.close()
