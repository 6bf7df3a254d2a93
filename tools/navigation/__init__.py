"""The navigation core under the MCP tools: everything a tool does to the drone or the plan, as plain functions.

The MCP tool modules (``tools.observe``, ``tools.views``, ``tools.grounding``, ``tools.ranking``, ``tools.look``,
``tools.mission``, ``tools.trajectory``, ``tools.execute``) validate their input, call this package and build
their output model; they never import each other. This package imports the shared tool modules
(``tools.context``, ``tools.schemas``, ``tools.errors``, ``tools.projection``, ``tools.detection``), the planners,
the drone link and the world model, and never a tool module.

Modules, lowest first (each imports only those above it in this list):

- ``perception``: grounding a phrase in one view (``ground_view``), which detections are plausibly the target.
- ``view_choice``: what each view shows of a target and which one to navigate with.
- ``visibility``: what a camera shows (the FPV camera now or after a turn, the top-view planner's coverage),
  and vantage points with a clear line of sight.
- ``paths``: whether a world path is flyable on the obstacle map; A* routes and lengths.
- ``hover``: hover points beside obstacles (standoffs, the onboard NMPC's safety cylinders).
- ``monitor``: the leg monitor (reached / stalled / failed) and the reach tolerance.
- ``legs``: planning one leg: which view's planner, relay points, the other planner, handover, A* fallback.
- ``flight``: flight primitives (take off, land, turn in place, face a point, fly to a point, approach).
- ``ordering``: the order of a mission's legs (order words, FPV first, shortest flight).
- ``planning``: ``plan_mission``'s steps: resolve targets, goals, landings, order, validation.
- ``executor``: flying a validated plan, one small state machine per leg.
"""
