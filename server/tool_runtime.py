"""Runs the tools of one drone off the event loop.

Every tool is ``spec.func(ctx, inp, progress=None) -> OutputModel`` (``tools.registry.ToolSpec``). They are
plain blocking functions (detector inference, diffusion sampling, a flight that lasts a minute), so the runtime
hands them to a pool of worker threads. Threads, not processes: the detector and planner weights live in the
``ToolContext`` and are loaded once, on first use, then shared by every worker; torch releases the GIL inside its
kernels. One world per server (one simulated arena, one drone link), so scaling across machines is zenoh's job
(planner workers as queryables, docs/architecture.md), not uvicorn's process workers.

Safety: a context whose ``real_vehicle`` attribute is true (a real drone adapter sets it) only runs
destructive tools when the server was started with ``AD_FLY_REAL_VEHICLE=true``; the simulator is always allowed.

Concurrency rules (``drone_link.lease.DroneLease``: the drone's one lock, which the runtime owns and hands to
every context it serves, so a world swap keeps it):
- destructive tools (those that move the drone) take the lease's flight slot without waiting: a second
  mission on the same drone is refused with ``tools.errors.Busy`` rather than queued behind a flight;
- a caller that gives up (MCP cancellation, REST abort) sets the call's cancel event: a non-destructive tool
  gets ``ToolCancelled`` at its next progress report; for a destructive one the lease's abort signal tells
  the flight loop to stop and hold, and the tool returns on its own.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Awaitable, Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol

from pydantic import BaseModel

from drone_link.lease import DroneLease

log = logging.getLogger(__name__)
TOOL_THREAD_PREFIX = "tools-"  # the worker threads' names: a flight record tells the tools' own reads by it
PROGRESS_FLUSH_S = 5.0  # how long a finished call waits for its progress notifications to go out

ProgressSink = Callable[[float, float | None, str | None], Awaitable[None]]


class ToolSpecLike(Protocol):
    """What the runtime needs of a ``tools.registry.ToolSpec`` (so tests can define small ones)."""

    name: str
    func: Callable[..., BaseModel]
    input_model: type[BaseModel]
    output_model: type[BaseModel]
    description: str
    read_only: bool
    destructive: bool


class ToolCancelled(Exception):
    """Raised inside a tool (at its next progress report) after its caller cancelled the call."""


class UnknownTool(KeyError):
    pass


@dataclass(eq=False)
class CallHandle:
    """One running tool call: its cancel event, so the caller can stop it from outside."""

    name: str
    cancel: threading.Event = field(default_factory=threading.Event)


def _collect_orphan(future: "asyncio.Future") -> None:
    """Retrieve the outcome of a call whose caller left, so nothing is reported as 'never retrieved'."""
    if future.cancelled():
        return
    exc = future.exception()
    if exc is not None and not isinstance(exc, ToolCancelled):
        log.warning("a cancelled tool call ended with %r", exc)


class ToolRuntime:
    """The tools of one drone, bound to its ``ToolContext``, executed on worker threads.

    ``context`` may be swapped (``reset``) between missions, e.g. to load another simulated scenario.
    """

    def __init__(self, tools: Sequence[ToolSpecLike], context: Any, *, workers: int = 2,
                 drone_id: str = "drone0", allow_real_vehicle: bool = False) -> None:
        names = [t.name for t in tools]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate tool names: {names}")
        self.tools: dict[str, ToolSpecLike] = {t.name: t for t in tools}
        self.lease = DroneLease()
        self.context = context
        self.drone_id = drone_id
        self.workers = workers
        self.allow_real_vehicle = allow_real_vehicle
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix=f"{TOOL_THREAD_PREFIX}{drone_id}")
        self._active: set[CallHandle] = set()
        self._active_lock = threading.Lock()
        self.recorder: Any = None  # a server.flight_record.FlightRecorder while a mission records

    # ---- lifecycle ------------------------------------------------------------------------------------
    @property
    def context(self) -> Any:
        return self._context

    @context.setter
    def context(self, context: Any) -> None:
        """Every context this runtime serves flies the same drone, under the runtime's lease."""
        if context is not None:
            context.lease = self.lease
        self._context = context

    def reset(self, context: Any) -> None:
        """Swap the world (another scenario / seed). Refused while the drone is executing."""
        if self.executing:
            from tools.errors import Busy

            raise Busy("the drone is executing a mission", hint="abort it or wait before changing the scenario")
        self.context = context

    @contextlib.contextmanager
    def recording(self, recorder: Any, *, close: bool = True):
        """Record this mission (``server.flight_record.FlightRecorder``): everything the context's source and
        drone deliver, and every tool call's result. The recorder is closed at the end unless ``close`` is off
        (a fleet mission's one record, which every drone of it writes into)."""
        attached = recorder.attach(self.context)
        self.recorder = recorder
        try:
            yield recorder
        finally:
            self.recorder = None
            attached.detach()
            if close:
                recorder.close()

    def close(self) -> None:
        self.cancel_all()
        self._pool.shutdown(wait=False, cancel_futures=True)

    @property
    def executing(self) -> bool:
        return self.lease.flying

    def cancel_all(self) -> int:
        """Cancel every running call (REST abort, shutdown). Returns how many were running."""
        with self._active_lock:
            handles = list(self._active)
        for h in handles:
            h.cancel.set()
        if handles:
            self._stop_drone()
        return len(handles)

    def _stop_drone(self) -> None:
        self.lease.abort.set()  # the flight loop holds the drone at its next state

    # ---- calls ----------------------------------------------------------------------------------------
    def spec(self, name: str) -> ToolSpecLike:
        try:
            return self.tools[name]
        except KeyError:
            raise UnknownTool(f"no tool {name!r}; known tools: {sorted(self.tools)}") from None

    async def call(self, name: str, arguments: dict[str, Any] | BaseModel,
                   progress: ProgressSink | None = None) -> BaseModel:
        """Validate ``arguments`` against the tool's input model and run it on a worker thread.

        Raises ``pydantic.ValidationError`` for bad arguments, whatever the tool raises (``tools.errors``), or
        ``asyncio.CancelledError`` when the awaiting task is cancelled (the tool is then told to stop).
        """
        spec = self.spec(name)
        inp = arguments if isinstance(arguments, spec.input_model) else spec.input_model.model_validate(
            arguments.model_dump() if isinstance(arguments, BaseModel) else arguments)
        loop = asyncio.get_running_loop()
        handle = CallHandle(name)
        sent: list[Future] = []  # progress notifications on their way to the caller

        def report(done: float, total: float | str | None = None, message: str | None = None) -> None:
            # Called from the worker thread; hops to the event loop without waiting for delivery.
            if isinstance(total, str):  # progress(done, "message") also accepted
                total, message = None, total
            # A planning tool stops at once; a flight is stopped by the abort hook instead, so the tool can
            # bring the drone to a hold rather than be torn out of the flight loop by an exception.
            if handle.cancel.is_set() and not spec.destructive:
                raise ToolCancelled(f"{name} was cancelled by its caller")
            if progress is not None:
                sent.append(asyncio.run_coroutine_threadsafe(progress(float(done), total, message), loop))

        def work() -> BaseModel:
            if spec.destructive and getattr(self.context, "real_vehicle", False) and not self.allow_real_vehicle:
                from tools.errors import InvalidRequest

                raise InvalidRequest("this drone is a real vehicle and flying real vehicles is disabled",
                                     hint="an operator must set AD_FLY_REAL_VEHICLE=true on the server")
            if spec.destructive:
                if not self.lease.flight.acquire():
                    from tools.errors import Busy

                    raise Busy(f"drone {self.drone_id} is already executing a mission",
                               hint="wait for it to finish or call abort_mission first")
                try:
                    return spec.func(self.context, inp, progress=report)
                finally:
                    self.lease.flight.release()
            return spec.func(self.context, inp, progress=report)

        with self._active_lock:
            self._active.add(handle)
        try:
            future = loop.run_in_executor(self._pool, work)
            try:
                # shield: a cancelled caller must not orphan the thread's future; we stop the tool instead.
                out = await asyncio.shield(future)
            except Exception as exc:
                if self.recorder is not None:
                    self.recorder.tool_result(name, inp.model_dump(mode="json"), None, f"{type(exc).__name__}: {exc}",
                                              drone_id=self.drone_id)
                raise
            except asyncio.CancelledError:
                handle.cancel.set()
                future.add_done_callback(_collect_orphan)
                if spec.destructive:
                    self._stop_drone()
                raise
        finally:
            with self._active_lock:
                self._active.discard(handle)
        # the result must not overtake the tool's last progress reports (a client expects 100 % before it);
        # bounded, so a caller that stopped reading cannot hold the result back
        pending = [asyncio.wrap_future(f) for f in sent if not f.done()]
        if pending:
            await asyncio.wait(pending, timeout=PROGRESS_FLUSH_S)
        if not isinstance(out, spec.output_model):
            out = spec.output_model.model_validate(out)
        if self.recorder is not None:
            self.recorder.tool_result(name, inp.model_dump(mode="json"), out, drone_id=self.drone_id)
        return out
