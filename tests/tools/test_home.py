"""return_home through the real link: a drone that flew somewhere flies back to its start pad and lands there; one
with no pad lands where it is."""

from __future__ import annotations

import math

import numpy as np

from tests.tools.scenes import arena, obj
from tools.home import return_home
from tools.navigation.flight import take_off_if_landed
from tools.schemas import ReturnHomeInput
from tools.simulated import simulated_context

PAD = (0.0, -1.1, 0.0)


def _fly_away(ctx) -> None:
    assert take_off_if_landed(ctx) is None
    p = ctx.drone.state().p
    res = ctx.drone.fly_path(np.array([p, [0.5, 0.2, 1.0]]), timeout_s=20)
    assert res.status == "reached", res.reason


def test_return_home_lands_on_the_pad(detector):
    with simulated_context(arena([obj("blue_box", -0.5, 0.5, size=(0.4, 0.4, 0.4))]), seed=0, drone_start=PAD,
                           detector=detector) as ctx:
        _fly_away(ctx)
        out = return_home(ctx, ReturnHomeInput())
        assert out.landed and out.at_home and out.drone.mode == "landed"
        assert math.dist(out.drone.position[:2], PAD[:2]) < 0.3  # within the leg monitor's reach, plus landing drift


def test_without_a_pad_it_lands_in_place(detector):
    with simulated_context(arena([]), seed=1, drone_start=PAD, detector=detector) as ctx:
        _fly_away(ctx)
        ctx.home = None  # a lab drone whose site file names no pad
        here = ctx.drone_state().position
        out = return_home(ctx, ReturnHomeInput())
        assert out.landed and not out.at_home and "in place" in out.message
        assert math.dist(out.drone.position[:2], here[:2]) < 0.3


def test_a_drone_on_the_floor_stays_there_and_says_where(detector):
    """Landed already: nothing is commanded (a land command on the floor is refused by the node), and at_home
    says whether that floor is its pad."""
    with simulated_context(arena([]), seed=2, drone_start=PAD, detector=detector) as ctx:
        out = return_home(ctx, ReturnHomeInput())
        assert out.landed and out.at_home and "already on the floor" in out.message
        ctx.home = (1.0, 1.0, 0.0)  # a pad elsewhere: it stands on the floor, not on its pad
        out = return_home(ctx, ReturnHomeInput())
        assert out.landed and not out.at_home and out.message == "already on the floor"


def test_an_earlier_abort_does_not_stop_the_flight_home(detector):
    with simulated_context(arena([]), seed=3, drone_start=PAD, detector=detector) as ctx:
        _fly_away(ctx)
        ctx.abort_event.set()  # abort_mission stopped the last flight; return_home is a new command
        out = return_home(ctx, ReturnHomeInput())
        assert out.landed and out.at_home, out.message
