"""Regenerate ``tests/sensors/data/lab_site/``: a ``kind: lab`` site whose cameras are image folders.

The frames are the simulator's renders of the paper's scenario 1 (trial 0) from the drone's start pose, so the
offline detector finds the same objects in them; the top camera's calibration file is written from the
simulator's own top camera (no distortion), in the format ``calibrate top-view`` writes.

    python tests/sensors/data/make_lab_site.py
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from sensors.calibration import IntrinsicCalibration, TopViewCalibration, write_top_view
from server.world import WorldSpec, load_scene
from sim.world import SimWorld

OUT = Path(__file__).resolve().parent / "lab_site"
SITE = """# A lab site whose cameras are image folders (made by tests/sensors/data/make_lab_site.py: the simulator's
# renders of scenario 1, so nothing here is a real recording). Paths are relative to this file's folder.
name: image-folder test site
kind: lab
arena: {{xmin: {arena.xmin}, xmax: {arena.xmax}, ymin: {arena.ymin}, ymax: {arena.ymax}, ceiling: {arena.ceiling}}}
geofence: {{margin_m: 0.2, ceiling_margin_m: 0.3}}
obstacles:
{obstacles}
top_camera:
  source: top
  calibration: top_view.yaml
  width: 128
  height: 128
fpv:
  kind: folder
  rgb: fpv/rgb
  depth: fpv/depth
  depth_scale_m: 0.001
  intrinsics: {{width: {w}, height: {h}, fx: {fx:.4f}, fy: {fy:.4f}, cx: {cx:.4f}, cy: {cy:.4f}}}
  mount: {{offset_m: [0.06, 0.0, 0.0], pitch_down_deg: 25.0}}
mocap:
  kind: natnet
  server: 127.0.0.1
  multicast: null
  drone_body: drone0
  tracked_objects:
{bodies}
  stale_timeout_s: 0.5
drone:
  id: drone0
  endpoint: tcp/127.0.0.1:7447
"""


def main() -> None:
    scene, start, yaw = load_scene(WorldSpec(scenario="scenario1", seed=0))
    world = SimWorld(scene, seed=0)
    (OUT / "top").mkdir(parents=True, exist_ok=True)
    (OUT / "fpv" / "rgb").mkdir(parents=True, exist_ok=True)
    (OUT / "fpv" / "depth").mkdir(parents=True, exist_ok=True)
    for i, heading in enumerate([yaw, yaw + math.radians(20)]):
        obs = world.observe(np.array([*start, heading]), t=0.5 * i)
        cv2.imwrite(str(OUT / "top" / f"{i:04d}.png"), obs.top_rgb[..., ::-1])
        cv2.imwrite(str(OUT / "fpv" / "rgb" / f"{i:04d}.png"), obs.fpv_rgb[..., ::-1])
        depth_mm = np.round(obs.fpv_depth * 1000.0).clip(0, 65535).astype(np.uint16)
        cv2.imwrite(str(OUT / "fpv" / "depth" / f"{i:04d}.png"), depth_mm)
    cam = world.top_camera
    intr = IntrinsicCalibration(cam.K, np.zeros(5), cam.width, cam.height, 0.0)
    H_floor_to_px = cam.K @ np.c_[cam.R_wc.T[:, 0], cam.R_wc.T[:, 1], -cam.R_wc.T @ cam.t_wc]
    H = np.linalg.inv(H_floor_to_px)
    write_top_view(OUT / "top_view.yaml", TopViewCalibration(intr, cam.R_wc, cam.t_wc, H / H[2, 2], 0.0, ()))
    fpv = obs.fpv_camera
    (OUT / "site.yaml").write_text(SITE.format(
        arena=scene.arena, w=fpv.width, h=fpv.height, fx=fpv.fx, fy=fpv.fy, cx=fpv.cx, cy=fpv.cy,
        obstacles="\n".join(f"  - {{shape: {o.shape.value}, x: {o.x:.4f}, y: {o.y:.4f}, yaw: {o.yaw:.4f}, "
                            f"size: [{o.size[0]:.4f}, {o.size[1]:.4f}, {o.size[2]:.4f}]}}"
                            for o in scene.objects if o.obstacle),
        bodies="\n".join(f"    {o.id}: {o.category}" for o in scene.objects if o.tracked)))
    print(f"wrote {OUT}; fpv intrinsics: {fpv.width}x{fpv.height} fx {fpv.fx:.4f} fy {fpv.fy:.4f} "
          f"cx {fpv.cx:.4f} cy {fpv.cy:.4f}; drone start {start}, yaw {yaw:.4f}")


if __name__ == "__main__":
    main()
