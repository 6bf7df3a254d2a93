"""The onboard layer of a fleet's separation: the other drones' states are moving obstacles for the NMPC, a drone
closer than the minimum separation makes the node hold (and refuse a resume), and a neighbour whose link is lost
stays an obstacle where it was last seen until it is seen landed.

The executive is driven by calling it (no transport); the last test flies two simulated drones on the wall clock,
each onboard node hearing the other's states over zenoh, on crossing legs."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from control.quadrotor import QuadrotorParams, hover_state
from drone_link.ground.client import DroneClient
from drone_link.onboard.executive import FlightExecutive, OnboardConfig, build_controller
from drone_link.simulated.node import build_sim_node, default_mocap
from drone_link.transport.session import free_tcp_port
from drone_link.vehicles.simulated import SimVehicleAdapter
from drone_link.wire.messages import Cause, Command, EventCode, Mode, Outcome, RefFlags, RefMsg
from sim.vehicle import PlantConfig, SimulatedQuadrotor
from world.scene import Scene

MIN_SEP = 0.75


class Collect:
    """The executive's output, kept."""

    def __init__(self) -> None:
        self.states, self.events = [], []

    def state(self, body, stamp) -> None:
        self.states.append(body)

    def event(self, body) -> None:
        self.events.append(body)


class SpyController:
    """The NMPC, with the obstacles it was last given kept."""

    def __init__(self, inner) -> None:
        self.inner, self.obstacles = inner, []

    def set_obstacles(self, cylinders) -> None:
        self.obstacles = list(cylinders)
        self.inner.set_obstacles(cylinders)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def hovering_executive(fleet=("other",)) -> tuple[FlightExecutive, Collect, SpyController]:
    params = QuadrotorParams()
    plant = SimulatedQuadrotor(params, PlantConfig(rate_hz=500.0), 0)
    plant.reset(hover_state((0.0, 0.0, 1.0)))
    cfg = OnboardConfig(drone_id="me", fleet=fleet, min_separation_m=MIN_SEP)
    out = Collect()
    spy = SpyController(build_controller(params, cfg))
    ex = FlightExecutive(SimVehicleAdapter(plant, None), cfg, out, controller=spy)
    ex.start(0.0)
    return ex, out, spy


def step(ex: FlightExecutive, t: float) -> None:
    ex.set_reference(RefMsg(0, 0.0, RefFlags(0)), int(t * 100) + 1, t, t)  # a fresh reference: no link failsafe
    ex.step(t)


def test_a_neighbour_is_a_moving_obstacle_and_too_close_holds():
    ex, out, spy = hovering_executive()
    step(ex, 0.0)
    assert ex.watchdog.mode is Mode.HOVER and spy.obstacles == []   # no neighbour heard yet
    x = hover_state((1.5, 0.0, 1.0))
    x[3] = -1.0                                                      # flying towards us at 1 m/s
    ex.fleet.update("other", x, Mode.TRACK, 0.0)  # its state of the step before
    step(ex, 0.01)
    (cyl,) = spy.obstacles
    assert cyl[0] == pytest.approx(1.5 - 0.3) and cyl[2] == pytest.approx(MIN_SEP - 0.30)  # ahead by its velocity
    assert ex.watchdog.mode is Mode.HOVER
    ex.fleet.update("other", hover_state((0.6, 0.1, 1.0)), Mode.HOVER, 0.01)
    step(ex, 0.02)
    assert ex.watchdog.mode is Mode.HOLD and ex.watchdog.cause is Cause.SEPARATION
    assert any(e.code is EventCode.TRANSITION and e.cause is Cause.SEPARATION for e in out.events)
    outcome, why = ex.command(Command.RESUME, None)
    assert outcome is Outcome.TOO_CLOSE and "other" in why
    ex.fleet.update("other", hover_state((2.0, 1.5, 1.0)), Mode.HOVER, 0.02)
    step(ex, 0.03)
    assert ex.command(Command.RESUME, None)[0] is Outcome.ACCEPTED and ex.watchdog.mode is Mode.HOVER


def test_a_lost_neighbour_stays_where_it_was_seen_until_it_is_seen_landed():
    ex, _, spy = hovering_executive()
    ex.fleet.update("other", hover_state((1.2, -0.4, 1.0)), Mode.HOLD, 0.0)
    for k in range(200):  # two seconds without a word from it
        step(ex, 0.01 * k)
    assert [c[:2] for c in spy.obstacles] == [pytest.approx((1.2, -0.4))]
    ex.fleet.update("other", hover_state((1.2, -0.4, 0.0)), Mode.LANDED, 1.99)
    step(ex, 2.0)
    assert spy.obstacles == []


def test_on_the_sim_clock_a_neighbours_state_of_the_same_step_waits_for_the_next():
    """One fleet clock: at node time t a node flies on the others' states from before t, never on one that may or
    may not have arrived while it flies t (the same trial at any thread timing)."""
    ex, _, spy = hovering_executive()
    ex.fleet.update("other", hover_state((1.0, 0.0, 1.0)), Mode.HOVER, 0.5)  # the same step's state, early
    step(ex, 0.5)
    assert spy.obstacles == []
    step(ex, 0.51)
    assert [c[:2] for c in spy.obstacles] == [pytest.approx((1.0, 0.0))]


def test_a_fleet_that_names_the_drone_itself_is_refused():
    with pytest.raises(ValueError, match="its own id"):
        hovering_executive(fleet=("me", "other"))


def test_two_drones_on_crossing_legs_keep_their_separation():
    """Drone a flies +x through the middle while b flies +y through it, on the wall clock; each node hears the other
    over zenoh. The centres never come closer than the minimum separation, and both legs end (reached, or held by
    the separation rule: never a collision)."""
    ep_a, ep_b = f"tcp/127.0.0.1:{free_tcp_port()}", f"tcp/127.0.0.1:{free_tcp_port()}"
    scene = Scene()
    starts = {"fa": (-1.0, 0.0, 1.0), "fb": (0.0, -1.0, 1.0)}
    goals = {"fa": (1.0, 0.0, 1.0), "fb": (0.0, 1.0, 1.0)}
    nodes = {
        "fa": build_sim_node(scene, starts["fa"], drone_id="fa", clock="wall", seed=1, listen=[ep_a],
                             connect=[ep_b], fleet=("fb",), min_separation_m=MIN_SEP, mocap=default_mocap(1)),
        "fb": build_sim_node(scene, starts["fb"], drone_id="fb", clock="wall", seed=2, listen=[ep_b],
                             connect=[ep_a], fleet=("fa",), min_separation_m=MIN_SEP, mocap=default_mocap(2)),
    }
    clients = {}
    try:
        for d, node in nodes.items():
            node.start()
            clients[d] = DroneClient(d, connect=[ep_a if d == "fa" else ep_b])
            assert clients[d].wait_connected(30)
        results, closest = {}, [np.inf]

        def watch(st) -> None:  # on a's states: the true distance between the two plants
            pa, pb = nodes["fa"].vehicle.true_state()[:3], nodes["fb"].vehicle.true_state()[:3]
            closest[0] = min(closest[0], float(np.linalg.norm(pa - pb)))

        def fly(d: str) -> None:
            results[d] = clients[d].fly_path(np.array([starts[d], goals[d]]), timeout_s=25,
                                            on_state=watch if d == "fa" else None, hold_timeout_s=3.0)

        threads = [threading.Thread(target=fly, args=(d,)) for d in nodes]
        for th in threads:
            th.start()
        for th in threads:
            th.join(60)
        assert set(results) == {"fa", "fb"}
        assert not any(r.collided for r in results.values())
        # the hold comes early enough (closing speed x braking time) to stop short of the separation; 5 cm of
        # the motion-capture and plant noise of a wall-clock run allowed
        assert closest[0] >= MIN_SEP - 0.05, closest[0]
        held = [e for r in results.values() for e in r.events if e.cause is Cause.SEPARATION]
        reached = [d for d, r in results.items() if r.status == "reached"]
        assert reached or held, {d: (r.status, r.reason) for d, r in results.items()}
    finally:
        for c in clients.values():
            c.close()
        for node in nodes.values():
            node.stop()
