"""Missions: run an instruction through an agent in the background, record everything, abort on request.

One ``MissionService`` per server. A submitted mission is stored ``queued``; a background task waits for the
drone (one mission per drone at a time, in submission order), marks it ``running``, optionally loads the
requested simulated world, lets the agent act through an in-memory MCP client, writes every tool call / result /
progress report as an event, then the plan, the result, the reply, token use and the artefact PNGs.
``POST /chat`` is a mission with a session: the conversation is stored and handed to the next message's agent.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcp import Client

from server.agents.addressing import AddressError, parse_address
from server.agents.base import Agent, AgentOutcome, ToolSession
from server.capabilities import HasDrone
from server.fleet import Fleet, UnknownDrone
from server.flight_record import RECORD_NAME, FlightRecorder, recorder_for
from server.models import ChatCreate, ChatPublic, MissionCreate
from server.report import DroneTrack
from server.settings import Settings
from server.store import ACTIVE, MissionRecord, MissionStore
from server.tool_runtime import ToolRuntime
from server.world import ContextFactory, WorldSpec
from tools.errors import ToolError

log = logging.getLogger(__name__)

AgentFactory = Callable[[str], Agent]


class AgentUnavailable(ValueError):
    """The request cannot run as asked (agent unavailable, unknown drone or scenario): HTTP 422."""


class MissionNotFound(LookupError):
    pass


class MissionNotActive(ValueError):
    pass


class DroneOffline(RuntimeError):
    """The drone a mission names has no live link now: HTTP 409, nothing is queued."""


def default_agent_factory(settings: Settings, anthropic_client: Any = None) -> AgentFactory:
    """'offline' -> OfflineAgent; 'claude' -> ClaudeAgent (needs ANTHROPIC_API_KEY or an injected client)."""

    def make(name: str) -> Agent:
        if name == "offline":
            from server.agents.offline import OfflineAgent

            return OfflineAgent()
        if name == "claude":
            from prompts import load_prompt
            from server.agents.claude import ClaudeAgent

            client = anthropic_client
            if client is None:
                if not settings.claude_enabled():
                    raise AgentUnavailable("the Claude agent needs ANTHROPIC_API_KEY; set it or use agent='offline'")
                import anthropic

                client = anthropic.AsyncAnthropic(api_key=settings.anthropic_api_key.get_secret_value(),
                                                  base_url=settings.anthropic_base_url)
            system = load_prompt("system") + "\n\n# Tool guidance\n\n" + load_prompt("tool_guidance")
            return ClaudeAgent(client, model=settings.model, system_prompt=system,
                               max_iterations=settings.max_agent_iterations, max_tokens=settings.max_tokens)
        raise AgentUnavailable(f"unknown agent {name!r}; use 'claude', 'offline' or 'auto'")

    return make


def _recorded(sink: Callable[[str, dict], None], recorder: FlightRecorder) -> Callable[[str, dict], None]:
    """The mission's event sink, also writing each event (progress reports aside) into the flight record."""

    def both(kind: str, data: dict) -> None:
        sink(kind, data)
        if kind != "progress":
            recorder.event(kind, data)
    return both


def shareable_targets(instruction: str) -> int:
    """How many drones an instruction can use: its targets when the fleet split shares them out (a plain
    navigation request), else one (``server.agents.fleet_split``)."""
    from server.agents.fleet_split import splittable
    from server.agents.parsing import InstructionError, parse_instruction

    try:
        parsed = parse_instruction(instruction)
    except InstructionError:
        return 1
    return len(parsed.targets) if splittable(parsed) else 1


async def park_landed(runtime: ToolRuntime) -> None:
    """Take a fleet's drone that a mission left in the air out of the others' way: the ``return_home`` tool
    through its runtime (the real-vehicle gate, the flight slot, a REST abort all apply), back to its start pad
    and down, or down where it is when it has no pad. A landed drone is no obstacle to the others, on the ground
    or onboard. A failure is logged, not raised: the mission's outcome stands."""
    ctx = runtime.context
    if not isinstance(ctx, HasDrone):
        return
    state = ctx.drone.state()
    if state is None or not state.airborne:
        return
    try:
        await runtime.call("return_home", {})
    except ToolError as exc:
        log.warning("drone %s did not land after its mission: %s", runtime.drone_id, exc)


def _root_cause(exc: BaseException) -> BaseException:
    """The first real error inside (nested) exception groups that anyio task groups wrap errors in."""
    while isinstance(exc, BaseExceptionGroup) and exc.exceptions:
        exc = exc.exceptions[0]
    return exc


class MissionService:
    def __init__(self, *, settings: Settings, store: MissionStore, fleet: Fleet | ToolRuntime, mcp_server: Any,
                 agent_factory: AgentFactory, context_factory: ContextFactory | None = None,
                 world: WorldSpec | None = None) -> None:
        self.settings = settings
        self.store = store
        self.fleet = fleet if isinstance(fleet, Fleet) else Fleet([fleet])
        self.mcp_server = mcp_server
        self.agent_factory = agent_factory
        self.context_factory = context_factory
        self.world = world or WorldSpec()
        self.artifacts_dir = Path(settings.artifacts_dir)
        self._tasks: dict[str, asyncio.Task] = {}
        self._shutting_down = False

    # ---- helpers --------------------------------------------------------------------------------------
    def artifact_dir(self, mission_id: str) -> Path:
        return self.artifacts_dir / mission_id

    def artifacts(self, mission_id: str) -> list[str]:
        d = self.artifact_dir(mission_id)
        return sorted(p.name for p in d.iterdir() if p.is_file()) if d.is_dir() else []

    def _scenario_ref(self, name: str) -> str:
        """What the world loads for a client's scenario name: a built-in scenario by name, or the file
        ``<AD_SCENARIO_DIR>/<name>.yaml``; never a path the client chose."""
        from sim.scenario import SCENARIO_DIR, ScenarioError, find_scenario

        try:
            path = find_scenario(name, self.settings.scenario_dir)
        except ScenarioError as exc:
            raise AgentUnavailable(str(exc)) from None
        return name if path.parent == SCENARIO_DIR else str(path)

    def _event(self, mission_id: str) -> Callable[[str, dict], None]:
        def sink(kind: str, data: dict) -> None:
            try:
                self.store.add_event(mission_id, kind, data)
            except Exception:  # an event that cannot be written must not stop the flight
                log.exception("could not store event %s of %s", kind, mission_id)
        return sink

    # ---- missions -------------------------------------------------------------------------------------
    async def submit(self, req: MissionCreate, *, idempotency_key: str | None = None,
                     session_id: str | None = None, history: list[Any] | None = None) -> tuple[MissionRecord, bool]:
        agent = self.settings.resolve_agent(req.agent)
        self.agent_factory(agent)  # fail now (422) rather than in the background if the agent cannot run
        if self.world.site is not None and (req.scenario is not None or req.seed is not None):
            raise AgentUnavailable(f"this server flies the site {self.world.site.name}; scenario and seed choose a "
                                   "simulated arena: leave them out")
        if len(self.fleet) > 1 and (req.scenario is not None or req.seed is not None):
            raise AgentUnavailable(f"this server flies a fleet of {len(self.fleet)} drones in one arena, which a "
                                   "mission cannot swap: leave scenario and seed out (start the server with "
                                   "--scenario/--seed to choose the arena)")
        if req.scenario is not None and self.context_factory is not None:
            from server.world import UnknownScenario, load_scene

            try:  # a typo in the scenario name is the caller's mistake: say so now
                spec = WorldSpec(scenario=self._scenario_ref(req.scenario), seed=req.seed or 0)
                await asyncio.to_thread(load_scene, spec)
            except UnknownScenario as exc:
                raise AgentUnavailable(str(exc)) from None
        drones, instruction = self._drones_for(req)
        record, created = self.store.create_mission(
            instruction=req.instruction, agent=agent, drone_id=",".join(drones), request=req.model_dump(),
            scenario=req.scenario, seed=req.seed, session_id=session_id, idempotency_key=idempotency_key)
        if created:
            self.store.add_event(record.id, "queued", {"agent": agent, "drones": drones})
            self._tasks[record.id] = asyncio.create_task(self._run(record.id, req, agent, history, drones,
                                                                   instruction), name=f"mission-{record.id}")
        return record, created

    def _drones_for(self, req: MissionCreate) -> tuple[list[str], str]:
        """The drones a mission flies and the instruction its agent gets (without the address): the drone the
        request names, else those the instruction names ("drone 1, ...", "both drones"), else the only drone, else
        free drones (no queued or running mission), one per target the agent can share out (one for a request
        whose meaning needs one drone), else the one with the shortest queue. Refused (nothing stored) for an
        unknown drone or one whose link is down."""
        fleet = self.fleet
        try:
            address = parse_address(req.instruction, fleet.ids) if len(fleet) > 1 else None
            named = [fleet.runtime(req.drone_id).drone_id] if req.drone_id is not None else None
        except (AddressError, UnknownDrone) as exc:
            raise AgentUnavailable(str(exc)) from None
        if named and address is not None and address.drones and address.drones != named:
            raise AgentUnavailable(f"the request names {named[0]} but the instruction speaks to "
                                   f"{', '.join(address.drones)}: name one")
        instruction = address.instruction if address is not None else req.instruction
        drones = named or (address.drones if address is not None else None)
        if drones is None:
            queued = self.queues()
            online = [d for d in fleet.ids if self._link_up(d)] or fleet.ids  # none online: the refusal below says so
            free = [d for d in online if not queued[d]]
            wanted = 1 if address is None else shareable_targets(instruction)
            drones = free[:max(wanted, 1)] or [min(online, key=lambda d: len(queued[d]))]
        for d in drones:
            if not self._link_up(d):
                raise DroneOffline(f"drone {d} is offline (no state from its onboard node); check its link, or "
                                   f"send the mission to another drone ({', '.join(x for x in fleet.ids if x != d)})")
        return drones, instruction

    def _link_up(self, drone_id: str) -> bool:
        ctx = self.fleet.runtime(drone_id).context
        if not isinstance(ctx, HasDrone) or len(self.fleet) == 1:
            # the world is still being built, or a lone drone: its mission queues and says itself what is wrong
            return True
        state = ctx.drone.state()
        return state is not None and not state.state_stale

    def queues(self) -> dict[str, list[str]]:
        """Each drone's active missions (running first, then queued in submission order)."""
        return self.active()[0]

    def active(self) -> tuple[dict[str, list[str]], dict[str, str]]:
        """One read of the store: each drone's queue (:meth:`queues`) and the mission running on each drone that
        has one (planning or flying)."""
        queues: dict[str, list[str]] = {d: [] for d in self.fleet.ids}
        running: dict[str, str] = {}
        active = [r for status in ("running", "queued") for r in self.store.list_missions(limit=500, status=status)]
        for rec in sorted(active, key=lambda r: (r.status != "running", r.created_at)):
            for d in rec.drone_id.split(","):
                queues.setdefault(d, []).append(rec.id)
                if rec.status == "running":
                    running.setdefault(d, rec.id)
        return queues, running

    async def _run(self, mission_id: str, req: MissionCreate, agent_name: str, history: list[Any] | None,
                   drones: list[str], instruction: str) -> AgentOutcome | None:
        sink = self._event(mission_id)
        outcome: AgentOutcome | None = None
        runtimes = [self.fleet.runtime(d) for d in drones]
        try:
            async with contextlib.AsyncExitStack() as leases:
                for runtime in sorted(runtimes, key=lambda r: r.drone_id):  # one order: no two missions deadlock
                    await leases.enter_async_context(runtime.lease.missions())  # FIFO per drone
                current = self.store.get_mission(mission_id)
                if current is None or current.status not in ACTIVE:
                    return None  # aborted while queued
                for runtime in runtimes:
                    await self._wait_drone_idle(runtime, sink)
                self.store.update_mission(mission_id, status="running")
                sink("started", {"agent": agent_name, "drones": drones})
                if len(self.fleet) == 1:
                    await self._maybe_switch_world(req, sink)
                outcome, tracks = await self._fly(mission_id, req, agent_name, history, runtimes, instruction, sink)
                names = await asyncio.to_thread(self._write_artifacts, mission_id, outcome, runtimes, tracks)
                status = "succeeded" if outcome.success else "failed"
                self.store.update_mission(mission_id, status=status, plan=outcome.plan, result=outcome.result,
                                          reply=outcome.reply, error=outcome.error,
                                          usage=outcome.usage.model_dump(), only_if_active=True)
                sink("finished", {"status": status, "success": outcome.success, "artifacts": names})
                return outcome
        except asyncio.CancelledError:
            if self._shutting_down:  # the process is stopping: the flight did not finish, nobody aborted it
                self.store.update_mission(mission_id, status="interrupted", error="the server stopped",
                                          only_if_active=True)
                sink("interrupted", {"reason": "server shutdown"})
            else:
                self.store.update_mission(mission_id, status="aborted", error="aborted", only_if_active=True)
                sink("aborted", {})
            raise
        except Exception as exc:
            log.exception("mission %s failed", mission_id)
            root = _root_cause(exc)
            self.store.update_mission(mission_id, status="failed", error=f"{type(root).__name__}: {root}",
                                      only_if_active=True)
            sink("failed", {"error": f"{type(root).__name__}: {root}"})
            return outcome
        finally:
            self._tasks.pop(mission_id, None)

    async def _fly(self, mission_id: str, req: MissionCreate, agent_name: str, history: list[Any] | None,
                   runtimes: list[ToolRuntime], instruction: str, sink: Callable[[str, dict], None]
                   ) -> tuple[AgentOutcome, dict[str, list]]:
        """The agent's run on ``runtimes``' drones, recorded (one flight record holding every drone) and tracked;
        on a fleet every drone of a mission that ended lands afterwards (at its pad), so that it stops being in the
        others' way; an aborted mission leaves its drones holding where they are."""
        agent = self.agent_factory(agent_name)
        contexts = [r.context for r in runtimes]
        recorder = recorder_for(contexts if len(contexts) > 1 else contexts[0],
                                self.artifact_dir(mission_id) / RECORD_NAME, instructions=[req.instruction],
                                agent=agent_name, scenario=req.scenario, seed=req.seed)
        tracks = {r.drone_id: DroneTrack(r.context).start() for r in runtimes}
        points: dict[str, list] = {}
        try:
            with contextlib.ExitStack() as recording:
                recording.callback(recorder.close)  # last out: an abort or a crash leaves a readable record too
                for runtime in runtimes:
                    recording.enter_context(runtime.recording(recorder, close=False))
                async with Client(self.mcp_server) as client:
                    # a fleet's missions address every call; one drone's calls stay as they always were
                    session = ToolSession(client, _recorded(sink, recorder),
                                          drones=[r.drone_id for r in runtimes] if len(self.fleet) > 1 else None)
                    outcome = await agent.run(self._addressed(instruction, runtimes, agent_name), session,
                                              history=history)
                if len(self.fleet) > 1:  # not after an abort or a crash: those leave the drones holding
                    await asyncio.gather(*(park_landed(r) for r in runtimes))
        finally:
            for drone_id, track in tracks.items():
                points[drone_id] = await track.stop()
        return outcome, points

    def _addressed(self, instruction: str, runtimes: list[ToolRuntime], agent_name: str) -> str:
        """What a fleet's LLM agent is told of the mission's drones (the offline agent reads ``session.drones``)."""
        if len(self.fleet) == 1 or agent_name == "offline":
            return instruction
        ids = ", ".join(r.drone_id for r in runtimes)
        return f"[drones for this mission: {ids}; pass `drone` on every tool call]\n{instruction}"

    @staticmethod
    async def _wait_drone_idle(runtime: ToolRuntime, sink: Callable[[str, dict], None],
                               timeout_s: float = 60.0) -> None:
        """A flight whose caller was cancelled (an abort) may still be braking: wait for its tool to return
        before the next mission takes the drone, rather than failing that mission as busy."""
        if not runtime.executing:
            return
        sink("waiting_for_drone", {"drone": runtime.drone_id})
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while runtime.executing and loop.time() < deadline:
            await asyncio.sleep(0.05)

    async def _maybe_switch_world(self, req: MissionCreate, sink: Callable[[str, dict], None]) -> None:
        if self.context_factory is None or self.world.site is not None:  # a real site is the one world it has
            return
        wanted = WorldSpec(scenario=self._scenario_ref(req.scenario) if req.scenario is not None
                           else self.world.scenario,
                           seed=req.seed if req.seed is not None else self.world.seed)
        if wanted == self.world:
            return
        new_ctx = await asyncio.to_thread(self.context_factory, wanted)
        runtime = self.fleet.lead
        old = runtime.context
        runtime.reset(new_ctx)
        self.world = wanted
        sink("world", wanted.model_dump())
        close = getattr(old, "close", None)
        if callable(close):
            await asyncio.to_thread(close)

    def _write_artifacts(self, mission_id: str, outcome: AgentOutcome, runtimes: list[ToolRuntime],
                         tracks: dict[str, list]) -> list[str]:
        """The mission's plots and report, drawn in the first drone's views with every drone's flown track."""
        from server.report import write_artifacts

        try:
            events = [e.model_dump() for e in self.store.events(mission_id)]
            data = dict(outcome.model_dump(), track=tracks[runtimes[0].drone_id],
                        tracks=tracks if len(tracks) > 1 else None)
            return write_artifacts(data, runtimes[0].context, self.artifact_dir(mission_id), events)
        except Exception:  # plots are a convenience; a plotting bug must not fail a flown mission
            log.exception("could not write artefacts of %s", mission_id)
            return []

    async def wait(self, mission_id: str, timeout: float | None = None) -> MissionRecord:
        task = self._tasks.get(mission_id)
        if task is not None:
            try:
                await asyncio.wait_for(asyncio.shield(task), timeout)
            except asyncio.CancelledError:
                if not task.cancelled():
                    raise
        rec = self.store.get_mission(mission_id)
        if rec is None:
            raise MissionNotFound(mission_id)
        return rec

    async def abort(self, mission_id: str, reason: str = "user request") -> MissionRecord:
        rec = self.store.get_mission(mission_id)
        if rec is None:
            raise MissionNotFound(f"no mission {mission_id!r}")
        if rec.status not in ACTIVE:
            raise MissionNotActive(f"mission {mission_id} is already {rec.status}; nothing to abort")
        self.store.add_event(mission_id, "abort_requested", {"reason": reason})
        was_running = rec.status == "running"
        self.store.update_mission(mission_id, status="aborted", error=f"aborted: {reason}", only_if_active=True)
        if was_running:
            for drone_id in rec.drone_id.split(","):
                runtime = self.fleet.runtime(drone_id)
                runtime.cancel_all()  # stops the tool thread at its next progress report and the drone now
                if "abort_mission" in runtime.tools:  # and tells the drone link to hover
                    try:
                        await runtime.call("abort_mission", {"reason": reason})
                    except Exception:
                        log.exception("abort_mission tool failed during REST abort of %s", drone_id)
        task = self._tasks.get(mission_id)
        if task is not None:
            task.cancel()
            try:
                await asyncio.wait_for(asyncio.shield(task), 10.0)
            except (asyncio.CancelledError, asyncio.TimeoutError, Exception):
                pass
        return self.store.get_mission(mission_id)  # type: ignore[return-value]

    # ---- chat -----------------------------------------------------------------------------------------
    async def chat(self, req: ChatCreate) -> ChatPublic:
        if req.session_id is not None:
            session = self.store.get_session(req.session_id)
            if session is None:
                raise MissionNotFound(f"no chat session {req.session_id!r}; omit session_id to start one")
        else:
            session = self.store.create_session(self.settings.resolve_agent(req.agent))
        mission_req = MissionCreate(instruction=req.message, agent=session.agent)  # type: ignore[arg-type]
        record, _ = await self.submit(mission_req, session_id=session.id, history=session.history)
        task = self._tasks.get(record.id)
        outcome = None
        if task is not None:
            try:
                outcome = await asyncio.shield(task)
            except asyncio.CancelledError:
                if not task.cancelled():
                    raise
        rec = self.store.get_mission(record.id)
        assert rec is not None
        history = outcome.history if outcome is not None else [*session.history,
                                                               {"role": "user", "content": req.message}]
        self.store.save_session_history(session.id, history)
        turns = sum(1 for m in history if m.get("role") == "user" and isinstance(m.get("content"), str))
        return ChatPublic(session_id=session.id, mission_id=rec.id, status=rec.status,  # type: ignore[arg-type]
                          reply=rec.reply or rec.error or "", turns=turns)

    async def shutdown(self) -> None:
        self._shutting_down = True
        if self._tasks:
            for runtime in self.fleet:
                runtime.cancel_all()
        for task in list(self._tasks.values()):
            task.cancel()
        for task in list(self._tasks.values()):
            try:
                await asyncio.wait_for(asyncio.shield(task), 5.0)
            except (asyncio.CancelledError, asyncio.TimeoutError, Exception):
                pass
