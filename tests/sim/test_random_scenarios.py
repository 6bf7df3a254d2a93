"""The procedural scenario generator: deterministic per seed, valid layouts, truthful requests."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.random_scenarios import TOP_HALF_M, WORDINGS, random_scenario, random_scenarios
from world.catalogue import CATALOGUE, resolve_name

SAMPLE = 8


@pytest.fixture(scope="module")
def drawn():
    return random_scenarios(SAMPLE, seed=7)


def test_same_seed_same_scenarios_and_another_seed_differs(drawn):
    again = [random_scenario(7, i) for i in range(3)]
    assert [d.scenario.model_dump() for d in again] == [d.scenario.model_dump() for d in drawn[:3]]
    other = random_scenario(8, 0)
    assert other.scenario.model_dump() != drawn[0].scenario.model_dump()


def test_layouts_do_not_overlap_and_leave_the_start_free(drawn):
    for d in drawn:
        trial = d.scenario.trial(0)
        objs = trial.scene.objects
        start = np.asarray(trial.drone_start[:2])[None]
        for i, a in enumerate(objs):
            assert not (a.obstacle and a.contains_xy(start, margin=0.3).any()), (d.scenario.name, a.id)
            for b in objs[i + 1:]:
                assert not a.contains_xy(b.footprint_polygon(16)).any(), (d.scenario.name, a.id, b.id)
                assert not b.contains_xy(a.footprint_polygon(16)).any(), (d.scenario.name, a.id, b.id)
            poly = a.footprint_polygon(16)
            assert trial.scene.arena.contains_xy(poly[:, 0], poly[:, 1]).all(), (d.scenario.name, a.id)


def test_requested_targets_are_present_and_absent_ones_really_absent(drawn):
    for d in drawn:
        scene = d.scenario.trial(0).scene
        (req,) = d.scenario.requests
        for t in req.targets:
            assert any(o.id == t or o.category == t for o in scene.objects), (req.instruction, t)
        for phrase in req.absent:
            key = resolve_name(phrase)
            assert key in CATALOGUE and phrase in req.instruction
            assert not scene.by_category(key), (req.instruction, phrase)


def test_nearest_to_target_is_clearly_the_nearest_instance():
    for d in (random_scenario(3, i, wording="nearest_to") for i in range(3)):
        assert d.wording == "nearest_to"
        scene = d.scenario.trial(0).scene
        (target_id,) = d.scenario.requests[0].targets
        target = scene.object(target_id)
        ref_name = d.scenario.requests[0].instruction.rsplit("the ", 1)[1]
        (ref,) = scene.by_category(resolve_name(ref_name))
        others = [o for o in scene.by_category(target.category) if o.id != target_id]
        assert others and all(math.dist((o.x, o.y), (ref.x, ref.y)) > math.dist((target.x, target.y), (ref.x, ref.y))
                              for o in others)


def test_every_wording_can_be_drawn_and_outside_top_targets_lie_outside():
    sample = [random_scenario(1, i, wording=w) for i, w in enumerate(WORDINGS)]
    assert [d.wording for d in sample] == list(WORDINGS)
    for d in sample + random_scenarios(6, seed=2):
        if "outside_top" in d.target_kinds:
            scene = d.scenario.trial(0).scene
            wanted = [o for o in scene.objects if any(o.id == t or o.category == t for t in d.scenario.requests[0].targets)]
            assert any(max(abs(o.x), abs(o.y)) > TOP_HALF_M for o in wanted)


def test_what_a_request_means_is_what_its_text_says():
    """``intended`` (what ``bench wording`` measures the parser against): each target phrase is in the text, in
    visiting order, with the kind the scene has (absent ones are the absent kinds), for every wording kind."""
    for wording in WORDINGS:
        for i in range(3):
            d = random_scenario(11, i, wording=wording)
            text, want = d.scenario.requests[0].instruction, d.intended
            assert len(want.targets) == len(want.kinds) >= 1, (text, want)
            if want.task == "landing_site":
                assert want.targets == ("landing site",) and want.kinds == ("landing_site",)
                continue
            at = [text.index(p) for p in want.targets]
            assert at == sorted(at), (text, want.targets)
            absent = {resolve_name(p) for p in d.scenario.requests[0].absent}
            scene = d.scenario.trial(0).scene
            for kind in want.kinds:
                assert (kind in absent) != bool(scene.by_category(kind)), (text, kind)
            assert want.ordered == d.scenario.requests[0].ordered and (want.reference is not None) == (
                wording == "nearest_to")
