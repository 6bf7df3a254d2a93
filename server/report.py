"""Mission artefacts: PNGs of both views with detections, a top-down plot of planned and flown paths, the
events as JSONL and a markdown report. Used by the REST missions (``GET /missions/{id}/artifacts/{name}``) and
by ``agentic-diffusion demo``.

The plots may draw the simulated scene's obstacle footprints for orientation: they are a picture for people,
read after the mission, and feed nothing back into the tools.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from server.capabilities import HasScene, ReportsDroneState
from server.images import ImageUnavailable, view_png

ARTIFACT_NAME = re.compile(r"^[a-z0-9_\-]{1,64}\.(png|md|jsonl|json|mcap)$")
COLORS = [(230, 57, 70), (29, 53, 87), (42, 157, 143), (233, 196, 106), (244, 162, 97), (131, 56, 236)]


def _boxes_by_view(groundings: list[dict[str, Any]]) -> dict[str, list[tuple[str, float, dict]]]:
    out: dict[str, list[tuple[str, float, dict]]] = {"fpv": [], "top": []}
    for g in groundings:
        view = g.get("view") or g.get("_view") or "top"
        if "candidates" in g:  # ground output: best candidate
            cands = g["candidates"][:1]
        else:  # rank_candidates output: every ranked candidate, best first
            cands = [r["candidate"] for r in g.get("ranked", [])]
        for c in cands:
            out.setdefault(view, []).append((c.get("phrase", "?"), float(c.get("score", 0.0)), c["box"]))
    return out


def annotated_view(ctx: Any, view: str, detections: list[tuple[str, float, dict]]) -> np.ndarray | None:
    """The view's RGB image (H, W, 3) with boxes and labels drawn, or None without an image."""
    import cv2

    try:
        png = view_png(ctx, view)
    except ImageUnavailable:
        return None
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    scale = max(1, int(round(256 / max(bgr.shape[:2]))))  # tiny sim images: enlarge so labels stay legible
    if scale > 1:
        bgr = cv2.resize(bgr, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    for i, (label, score, box) in enumerate(detections):
        c = COLORS[i % len(COLORS)][::-1]
        p0 = (int(box["col_min"] * scale), int(box["row_min"] * scale))
        p1 = (int(box["col_max"] * scale), int(box["row_max"] * scale))
        cv2.rectangle(bgr, p0, p1, c, 2)
        cv2.putText(bgr, f"{label} {score:.2f}", (p0[0], max(12, p0[1] - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, c, 1,
                    cv2.LINE_AA)
    return bgr[..., ::-1].copy()


def _paths(outcome: dict[str, Any]) -> tuple[list[tuple[str, np.ndarray]], list[tuple[str, np.ndarray]]]:
    planned: list[tuple[str, np.ndarray]] = []
    flown: list[tuple[str, np.ndarray]] = []
    result = outcome.get("result") or {}
    for leg in result.get("legs", []):
        if leg.get("planned_path_world"):
            planned.append((f"leg {leg['index'] + 1}: {leg['target']} ({leg['view']})",
                            np.asarray(leg["planned_path_world"], float)))
        fl = leg.get("flown") or {}
        for key in ("path_world", "positions", "path"):
            if fl.get(key):
                flown.append((f"leg {leg['index'] + 1}", np.asarray(fl[key], float)))
                break
    if not flown:  # a fleet's: every drone's sampled track; one drone's: its own
        tracks = outcome.get("tracks") or {"": outcome.get("track") or []}
        for drone, track in tracks.items():
            if len(track) > 1:
                flown.append((f"{drone} track (sampled)".strip(), np.asarray(track, float)))
    if not planned:
        for i, tr in enumerate(outcome.get("trajectories", [])):
            if tr.get("path_world"):
                planned.append((f"preview {i + 1} ({tr.get('view')})", np.asarray(tr["path_world"], float)))
    return planned, flown


def paths_figure(outcome: dict[str, Any], scene: Any, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle

    fig, ax = plt.subplots(figsize=(6, 6), dpi=110)
    if scene is not None:
        a = scene.arena
        ax.add_patch(Rectangle((a.xmin, a.ymin), a.xmax - a.xmin, a.ymax - a.ymin, fill=False, ls="--", color="0.4"))
        for o in scene.objects:
            if o.obstacle or o.landing_site:
                ax.add_patch(Polygon(o.footprint_polygon(), closed=True, alpha=0.35,
                                     color=np.asarray(o.color) / 255.0))
        ax.set_xlim(a.xmin - 0.2, a.xmax + 0.2)
        ax.set_ylim(a.ymin - 0.2, a.ymax + 0.2)
    planned, flown = _paths(outcome)
    for label, p in planned:
        ax.plot(p[:, 0], p[:, 1], "-", lw=1.5, label=f"planned {label}")
    for label, p in flown:
        ax.plot(p[:, 0], p[:, 1], "k:", lw=1.5, label=f"flown {label}")
    result = outcome.get("result") or {}
    ends = [leg["flown"]["final_position"] for leg in result.get("legs", []) if leg.get("flown")]
    if ends and not flown:
        start = (outcome.get("observation") or {}).get("drone", {}).get("position")
        pts = np.asarray(([start] if start else []) + ends, float)
        ax.plot(pts[:, 0], pts[:, 1], "ko--", ms=4, lw=0.8, label="flown (leg end points)")
    for leg in (outcome.get("plan") or {}).get("legs", []):
        g = leg["goal_world"]
        ax.plot(g[0], g[1], "r*", ms=12)
        ax.annotate(f"{leg['index'] + 1}. {leg['target']}", (g[0], g[1]), textcoords="offset points", xytext=(5, 5),
                    fontsize=8)
    start = (outcome.get("observation") or {}).get("drone", {}).get("position")
    if start:
        ax.plot(start[0], start[1], "g^", ms=9, label="drone start")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(outcome.get("instruction", "")[:70], fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_artifacts(outcome: dict[str, Any], ctx: Any, out_dir: Path, events: list[dict] | None = None) -> list[str]:
    """Write the mission's artefacts into ``out_dir``; returns the file names written."""
    import cv2

    out_dir.mkdir(parents=True, exist_ok=True)
    names: list[str] = []
    boxes = _boxes_by_view(outcome.get("groundings", []))
    for view in ("fpv", "top"):
        img = annotated_view(ctx, view, boxes.get(view, []))
        if img is not None:
            cv2.imwrite(str(out_dir / f"{view}.png"), img[..., ::-1])
            names.append(f"{view}.png")
    paths_figure(outcome, ctx.scene if isinstance(ctx, HasScene) else None, out_dir / "paths.png")
    names.append("paths.png")
    if events is not None:
        with open(out_dir / "events.jsonl", "w", encoding="utf-8") as f:
            for e in events:
                f.write(json.dumps(e, default=str) + "\n")
        names.append("events.jsonl")
    (out_dir / "report.md").write_text(markdown_report(outcome, names), encoding="utf-8")
    names.append("report.md")
    return names


def markdown_report(outcome: dict[str, Any], images: list[str]) -> str:
    lines = [f"# Mission: {outcome.get('instruction', '')}", "",
             f"- agent: `{outcome.get('agent')}`",
             f"- outcome: **{'success' if outcome.get('success') else 'not successful'}**"]
    if outcome.get("error"):
        lines.append(f"- error: {outcome['error']}")
    usage = outcome.get("usage") or {}
    if usage.get("iterations"):
        lines.append(f"- LLM turns: {usage['iterations']}, tokens in/out: {usage.get('input_tokens')}/"
                     f"{usage.get('output_tokens')}")
    lines += ["", "## Reply", "", outcome.get("reply", ""), ""]
    plan = outcome.get("plan") or {}
    if plan.get("legs"):
        lines += ["## Plan", "", f"Order: {plan.get('order_reason', '')}", "",
                  "| # | target | view | planner | goal (x, y, z) [m] | tracked object |", "|---|---|---|---|---|---|"]
        for leg in plan["legs"]:
            g = ", ".join(f"{v:.2f}" for v in leg["goal_world"])
            lines.append(f"| {leg['index'] + 1} | {leg['target']} | {leg['view']} | {leg['planner']} | ({g}) | "
                         f"{leg.get('tracked_object_id') or '-'} |")
        lines.append("")
    result = outcome.get("result") or {}
    if result.get("legs"):
        lines += ["## Flight", "", "| # | target | status | planner ok | replans | flown [m] | final dist [m] | cause |",
                  "|---|---|---|---|---|---|---|---|"]
        for leg in result["legs"]:
            fl = leg.get("flown") or {}
            lines.append(f"| {leg['index'] + 1} | {leg['target']} | {leg['status']} | {leg['planner_success']} | "
                         f"{leg['replans']} | {fl.get('path_length_m', float('nan')):.2f} | "
                         f"{fl.get('final_distance_m', float('nan')):.2f} | {leg.get('cause') or ''} |")
        lines += ["", f"Duration {result.get('duration_s', 0):.1f} s, collided: {result.get('collided')}. "
                      f"{result.get('message', '')}", ""]
    calls = outcome.get("tool_calls", [])
    if calls:
        lines += ["## Tool calls", ""]
        lines += [f"{i + 1}. `{c['name']}` {'(error)' if c['is_error'] else ''} {c['duration_s']:.3f} s"
                  for i, c in enumerate(calls)]
        lines.append("")
    for name in images:
        if name.endswith(".png"):
            lines += [f"![{name}]({name})", ""]
    return "\n".join(lines)


class DroneTrack:
    """Samples the drone's position while a mission runs (for the flown-path plot).

    Wall-clock sampling at ``hz`` of ``ctx.drone_state()``: the tools report each leg's summary, not the whole
    state history, so the report records the track itself. ``start()`` / ``await stop()`` from the event loop.
    """

    def __init__(self, ctx: Any, hz: float = 10.0) -> None:
        self.ctx = ctx
        self.period = 1.0 / hz
        self.points: list[tuple[float, float, float]] = []
        self._task = None

    def _sample(self) -> None:
        if isinstance(self.ctx, ReportsDroneState):
            p = tuple(float(v) for v in self.ctx.drone_state().position)
            if not self.points or max(abs(a - b) for a, b in zip(p, self.points[-1], strict=True)) > 1e-3:
                self.points.append(p)

    async def _run(self) -> None:
        import asyncio

        while True:
            try:
                await asyncio.to_thread(self._sample)
            except Exception:  # a sampling hiccup must not end the mission
                pass
            await asyncio.sleep(self.period)

    def start(self) -> "DroneTrack":
        import asyncio

        self._task = asyncio.create_task(self._run())
        return self

    async def stop(self) -> list[tuple[float, float, float]]:
        import asyncio

        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
        return self.points
