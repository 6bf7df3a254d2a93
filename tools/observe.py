"""observe and get_drone_state."""

from __future__ import annotations

from tools.context import ProgressFn, ToolContext
from tools.errors import DependencyUnavailable
from tools.navigation.flight import take_off_if_landed
from tools.schemas import DroneState, GetDroneStateInput, ObserveInput, ObserveOutput, ViewInfo


def observe(ctx: ToolContext, inp: ObserveInput, progress: ProgressFn | None = None) -> ObserveOutput:
    """A synchronized observation; the server attaches ``ctx.view_png('top')`` and ``ctx.view_png('fpv')``."""
    if inp.refresh and inp.hover_first:
        # On the floor the FPV camera sees the scene from 5 cm up (nothing like the flight-altitude views the
        # detector and FPV planner know) and the top camera sees the drone's own take-off spot: look from a hover.
        why = take_off_if_landed(ctx)
        if why:
            raise DependencyUnavailable(f"could not take off to observe: {why}",
                                        "check the drone link, or observe with hover_first=false")
    obs_id, obs = ctx.observe(refresh=inp.refresh)
    views = []
    for view, img, cam in (("top", obs.top_rgb, obs.top_camera), ("fpv", obs.fpv_rgb, obs.fpv_camera)):
        views.append(ViewInfo(view=view, width=int(img.shape[1]), height=int(img.shape[0]), has_depth=view == "fpv",
                              camera_position=tuple(float(v) for v in cam.t_wc)))
    state = ctx.drone_state()
    return ObserveOutput(observation_id=obs_id, t=float(obs.t), drone=state, views=views,
                         tracked_objects=ctx.tracked_objects(float(obs.t)))


def get_drone_state(ctx: ToolContext, inp: GetDroneStateInput, progress: ProgressFn | None = None) -> DroneState:
    return ctx.drone_state()
