"""The mission report's paths: legs' planned and flown paths, else the sampled tracks (every drone's of a fleet)."""

from __future__ import annotations

from server.report import _paths


def test_a_fleet_report_draws_every_drones_track():
    outcome = {"result": {"legs": []}, "track": [[0, 0, 1], [1, 0, 1]],
               "tracks": {"drone0": [[0, 0, 1], [1, 0, 1]], "drone1": [[2, 0, 1], [2, 1, 1]], "drone2": [[3, 0, 0]]}}
    _, flown = _paths(outcome)
    assert [label for label, _ in flown] == ["drone0 track (sampled)", "drone1 track (sampled)"]  # drone2 never moved
    _, alone = _paths({"result": {"legs": []}, "track": [[0, 0, 1], [1, 0, 1]]})
    assert [label for label, _ in alone] == ["track (sampled)"]
