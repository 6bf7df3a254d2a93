"""bench fleet's trial generator: what it asks for is in the top camera's view and reachable by a flight."""

from __future__ import annotations

import numpy as np

from bench.fleet import reachable_objects, trial_mission
from server.world import WorldSpec, arena_pads, load_scene
from tools.context import ObstacleMap, ToolConfig


def test_an_object_sealed_in_a_pocket_is_not_asked_for():
    """Seed 1's black box stands in a pocket that the drawer, a plant and the arena's edge seal at the flight
    altitude (obstacles inflated as the planner inflates them): no flight reaches it, so no trial asks for it."""
    scene, _, _ = load_scene(WorldSpec(seed=1), drones=3)
    reach = reachable_objects(scene)
    assert "black_box_0" not in reach and "drawer_0" in reach
    _, targets, instruction = trial_mission(1)
    assert "black box" not in targets and instruction == "find the " + " and the ".join(targets)


def test_an_open_arena_has_every_object_reachable():
    scene, _, _ = load_scene(WorldSpec(seed=0), drones=3)
    assert reachable_objects(scene) == {o.id for o in scene.objects}
    cfg = ToolConfig()  # the check flies from the first pad on the tools' own flight grid: free there
    grid = ObstacleMap.from_scene(scene).grid(cfg.altitude_m, cfg.obstacle_inflation_m, cfg.grid_resolution_m)
    assert grid.is_free_xy(np.asarray(arena_pads(1)[0][:2], float)[None])[0]
