"""Training and evaluation data for the offline detector: simulator renders of both views with box labels.

Scenes are seeded flight arenas (``sim.generators.generate_arena``) holding a random subset of the paper's
targets (sometimes twice, e.g. two landing pads) and distractors. The top view is the fixed arena camera (the
drone drawn as an extra object half of the time); FPV images come from random drone poses in free space,
mostly facing an object. Rendering uses the simulator's domain randomisation. Labels come from the renderer's
per-pixel object ids (``render_ids``): the box of each object's visible pixels and its category — ground truth
used only for LABELS, never at inference.

    data = build(n_scenes=600, seed0=0)      # dict of numpy arrays, see ``build``
    np.savez_compressed(path, **data)

The same renders of held-out seeds are ``bench detector``'s test images (``bench.judging.grounding_queries``).
"""

from __future__ import annotations

import math

import numpy as np
from tqdm import tqdm

TOP_SIZE = 128      # canonical input size of the detector (the detector resizes other sizes to this width)
FPV_SHAPE = (85, 128)
MIN_PIXELS = 6      # fewer visible pixels than this: not labelled (and not counted in evaluation)


def categories() -> list[str]:
    from world.catalogue import DISTRACTORS, PAPER_TARGETS
    return list(PAPER_TARGETS) + [d for d in DISTRACTORS if d not in PAPER_TARGETS]


def vocabulary() -> dict[str, list[str]]:
    """Category -> names (display name first) for the phrase matcher."""
    from world.catalogue import CATALOGUE
    out = {}
    for c in categories():
        k = CATALOGUE[c]
        out[c] = [k.display_name.lower(), *[n for n in k.names() if n != k.display_name.lower()]]
    return out


def _scene(seed: int):
    from sim.generators import SceneGenerationError, generate_arena
    from world.catalogue import PAPER_TARGETS

    rng = np.random.default_rng([seed, 17])
    for attempt in range(6):
        n_t = int(rng.integers(2, 6))
        targets = [str(t) for t in rng.choice(PAPER_TARGETS, size=n_t, replace=False)]
        if rng.random() < 0.25:  # duplicates for candidate ranking (two landing pads, two medical bags...)
            targets.append(str(rng.choice(["landing_site", "medical_bag", "blue_box", "water_can", "person"])))
        n_d = int(rng.integers(0, 5)) if attempt < 3 else 0
        try:
            return generate_arena(int(seed * 7 + attempt), objects=targets, n_distractors=n_d,
                                  min_gap_m=float(rng.uniform(0.15, 0.35)))
        except SceneGenerationError:
            continue
    return generate_arena(int(seed), n_distractors=0)


def _drone_object(x: float, y: float, z: float):
    from world.scene import SceneObject
    return SceneObject(id="drone", category="drone", x=x, y=y, size=(0.32, 0.32, 0.08), z0=z, color=(35, 35, 40),
                       obstacle=False)


def _fpv_pose(scene, rng) -> tuple[np.ndarray, float] | None:
    from world.occupancy import clearance_at

    a = scene.arena
    for _ in range(40):
        p = np.array([rng.uniform(a.xmin + 0.2, a.xmax - 0.2), rng.uniform(a.ymin + 0.2, a.ymax - 0.2),
                      rng.uniform(0.5, 1.5)])
        if clearance_at(scene, p[None, :2], z_flight=float(p[2]), band=0.1)[0] < 0.25:
            continue
        if scene.objects and rng.random() < 0.85:
            o = scene.objects[int(rng.integers(len(scene.objects)))]
            d = math.hypot(o.x - p[0], o.y - p[1])
            if d < 0.3:
                continue
            yaw = math.atan2(o.y - p[1], o.x - p[0]) + rng.normal(0, math.radians(30))
        else:
            yaw = rng.uniform(-math.pi, math.pi)
        return p, float(yaw)
    return None


def boxes_from_ids(ids: np.ndarray, n_objects: int, min_pixels: int = MIN_PIXELS):
    """(index, box (r0, c0, r1, c1) exclusive, pixel count) for every object index 0..n_objects-1 in ``ids``."""
    out = []
    for i in np.unique(ids):
        if i < 0 or i >= n_objects:
            continue
        rr, cc = np.nonzero(ids == i)
        if len(rr) < min_pixels:
            continue
        out.append((int(i), (float(rr.min()), float(cc.min()), float(rr.max() + 1), float(cc.max() + 1)), len(rr)))
    return out


def _visible_fraction(scene, obj_index: int, camera, visible_px: int) -> tuple[float, float]:
    """(visible share, in-frame share) of the object's silhouette: its visible pixels, and its pixels inside the
    image when alone, over its pixels when rendered alone on a canvas extended by the image's size on every side
    (same intrinsics). The image border hides an object as an occluder does: a drawer cut by the border to a
    sliver is not "visible"."""
    from dataclasses import replace

    from sim.render import render_ids
    H, W = camera.height, camera.width
    canvas = replace(camera, width=3 * W, height=3 * H, cx=camera.cx + W, cy=camera.cy + H)
    alone = render_ids(scene.with_objects([scene.objects[obj_index]]), canvas) == 0
    full = int(alone.sum())
    if not full:
        return 0.0, 0.0
    return min(1.0, visible_px / full), int(alone[H:2 * H, W:2 * W].sum()) / full


def build(n_scenes: int, seed0: int = 0, *, fpv_per_scene: int = 1, with_visibility: bool = False,
          desc: str = "renders") -> dict[str, np.ndarray]:
    """Render ``n_scenes`` scenes (seeds seed0 ...): one top image and ``fpv_per_scene`` FPV images each.

    Returns arrays: top_images (N, 128, 128, 3) uint8, fpv_images (M, 85, 128, 3) uint8, fpv_depth (M, 85, 128)
    float16, and per label: {view}_img (L,) image index, {view}_box (L, 4), {view}_cat (L,) category index,
    {view}_px (L,) visible pixels, {view}_vis (L,) visible share of the object's silhouette (hidden by other
    objects or by the image border) and {view}_inframe (L,) its share inside the image (both only with
    ``with_visibility``, else -1).
    """
    from sim.render import DomainRandomization, render_fpv, render_ids, render_top
    from world.camera import fpv_camera, top_camera_for

    cats = categories()
    dr = DomainRandomization()
    data: dict[str, list] = {k: [] for k in ("top_images", "fpv_images", "fpv_depth")}
    keys = ("img", "box", "cat", "px", "vis", "inframe")
    lab = {v: {k: [] for k in keys} for v in ("top", "fpv")}
    for s in tqdm(range(seed0, seed0 + n_scenes), desc=desc, mininterval=5.0):
        scene = _scene(s)
        rng = np.random.default_rng([s, 99])
        index = {i: cats.index(o.category) for i, o in enumerate(scene.objects) if o.category in cats}
        # top view, the drone drawn half of the time
        cam = top_camera_for(scene, size_px=TOP_SIZE)
        extra = ()
        if rng.random() < 0.5:
            extra = (_drone_object(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.5, 1.5)),)
        img = render_top(scene, cam, randomization=dr, seed=int(s), extra_objects=extra)
        ids = render_ids(scene, cam, extra_objects=extra)
        k_img = len(data["top_images"])
        data["top_images"].append(img)
        for i, box, px in boxes_from_ids(ids, len(scene.objects)):
            if i in index:
                vis, inframe = _visible_fraction(scene, i, cam, px) if with_visibility else (-1.0, -1.0)
                for key, val in zip(keys, (k_img, box, index[i], px, vis, inframe)):
                    lab["top"][key].append(val)
        for j in range(fpv_per_scene):
            pose = _fpv_pose(scene, rng)
            if pose is None:
                continue
            fc = fpv_camera(pose[0], pose[1], width=FPV_SHAPE[1], height=FPV_SHAPE[0])
            rgb, depth = render_fpv(scene, fc, randomization=dr, seed=int(s * 31 + j))
            ids = render_ids(scene, fc)
            k_img = len(data["fpv_images"])
            data["fpv_images"].append(rgb)
            data["fpv_depth"].append(depth.astype(np.float16))
            for i, box, px in boxes_from_ids(ids, len(scene.objects)):
                if i in index:
                    vis, inframe = _visible_fraction(scene, i, fc, px) if with_visibility else (-1.0, -1.0)
                    for key, val in zip(keys, (k_img, box, index[i], px, vis, inframe)):
                        lab["fpv"][key].append(val)
    out = {k: np.stack(v) for k, v in data.items()}
    for v in ("top", "fpv"):
        out[f"{v}_img"] = np.asarray(lab[v]["img"], np.int32)
        out[f"{v}_box"] = np.asarray(lab[v]["box"], np.float32).reshape(-1, 4)
        out[f"{v}_cat"] = np.asarray(lab[v]["cat"], np.int16)
        out[f"{v}_px"] = np.asarray(lab[v]["px"], np.int32)
        out[f"{v}_vis"] = np.asarray(lab[v]["vis"], np.float32)
        out[f"{v}_inframe"] = np.asarray(lab[v]["inframe"], np.float32)
    out["categories"] = np.asarray(cats)
    return out


def view_images(d: dict, view: str, use_depth: bool = True):
    """(images, per-image depth or None): FPV renders carry their depth; the top view has none."""
    if view == "top":
        return d["top_images"], None
    return d["fpv_images"], d.get("fpv_depth") if use_depth else None
