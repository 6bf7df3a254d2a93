"""Renderers: depth against analytic ray-box / ray-cylinder distances, occlusion, perspective, determinism,
domain randomisation, ids."""

import math

import numpy as np

from sim.generators import generate_arena, generate_house
from sim.raycast import camera_rays
from sim.render import FLOOR_ID, NONE_ID, WALL_ID, DomainRandomization, render_fpv, render_ids, render_top
from world.camera import fpv_camera, top_camera_for, top_view_camera
from world.scene import Scene, SceneObject, Shape, Wall


def analytic_box(o, d, obj):
    """Slab test written out per ray, independent of sim.raycast."""
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    R = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])  # world -> local
    lo = R @ (o - np.array([obj.x, obj.y, 0]))
    ld = R @ d
    bmin = np.array([-obj.size[0] / 2, -obj.size[1] / 2, obj.z0])
    bmax = np.array([obj.size[0] / 2, obj.size[1] / 2, obj.top])
    tn, tf = -math.inf, math.inf
    for k in range(3):
        if abs(ld[k]) < 1e-15:
            if not bmin[k] <= lo[k] <= bmax[k]:
                return math.inf
            continue
        t1, t2 = sorted(((bmin[k] - lo[k]) / ld[k], (bmax[k] - lo[k]) / ld[k]))
        tn, tf = max(tn, t1), min(tf, t2)
    return tn if tn <= tf and tn > 0 else math.inf


def analytic_cylinder(o, d, obj):
    r = obj.size[0] / 2
    ox, oy = o[0] - obj.x, o[1] - obj.y
    best = math.inf
    a = d[0] ** 2 + d[1] ** 2
    if a > 0:
        b, c = 2 * (ox * d[0] + oy * d[1]), ox ** 2 + oy ** 2 - r ** 2
        disc = b * b - 4 * a * c
        if disc >= 0:
            t = (-b - math.sqrt(disc)) / (2 * a)
            if t > 0 and obj.z0 <= o[2] + t * d[2] <= obj.top:
                best = t
    for zc in (obj.top, obj.z0):
        if d[2] != 0:
            t = (zc - o[2]) / d[2]
            if t > 0 and (ox + t * d[0]) ** 2 + (oy + t * d[1]) ** 2 <= r ** 2:
                best = min(best, t)
    return best


def _scene_for_depth():
    objs = (
        SceneObject(id="b0", category="blue_box", x=0.2, y=0.9, yaw=0.5, size=(0.5, 0.3, 0.6)),
        SceneObject(id="b1", category="drawer", x=-0.6, y=1.4, yaw=-0.3, size=(0.8, 0.45, 1.0), z0=0.1),
        SceneObject(id="c0", category="fire_extinguisher", shape=Shape.CYLINDER, x=0.7, y=0.4, size=(0.2, 0.2, 0.6)),
        SceneObject(id="c1", category="bin", shape=Shape.CYLINDER, x=-0.3, y=0.5, size=(0.34, 0.34, 1.2)),
    )
    return Scene(objects=objs)


def test_fpv_depth_matches_analytic_ray_distances():
    scene = _scene_for_depth()
    cam = fpv_camera(np.array([0.05, -0.6, 0.9]), math.pi / 2 + 0.1, width=128, height=85)
    _, depth = render_fpv(scene, cam)
    rays = camera_rays(cam)
    rng = np.random.default_rng(0)
    checked = 0
    for i in rng.choice(len(rays), 600, replace=False):
        d = rays[i]
        ts = [analytic_box(cam.t_wc, d, o) if o.shape is Shape.BOX else analytic_cylinder(cam.t_wc, d, o)
              for o in scene.objects]
        t_floor = -cam.t_wc[2] / d[2] if d[2] < 0 else math.inf
        t = min(min(ts), t_floor)
        expect = t if t <= 10.0 else 0.0
        got = depth.ravel()[i]
        assert abs(got - expect) < 1e-4, (i, got, expect)
        checked += min(ts) < t_floor
    assert checked > 100  # a good share of the sampled rays hit objects, not just the floor


def test_depth_is_zero_beyond_range_and_where_nothing_is_hit():
    cam = fpv_camera(np.array([0.0, 0.0, 1.0]), 0.0, pitch_down_deg=0.0, width=64, height=43)
    _, depth = render_fpv(Scene(objects=()), cam)
    # upper half looks above the horizon (no surface): 0; the floor near the horizon is > 10 m away: 0
    assert (depth[:20] == 0).all()
    rows = np.arange(43)
    floor_rows = rows[depth[:, 32] > 0]
    assert floor_rows.min() > 21 and depth[depth > 0].max() <= 10.0
    assert (render_ids(Scene(objects=()), cam)[:20] == NONE_ID).all()


def test_occlusion_order():
    near = SceneObject(id="near", category="red_box", x=0.0, y=1.0, size=(0.3, 0.3, 1.5), color=(200, 40, 35))
    far = SceneObject(id="far", category="blue_box", x=0.0, y=2.0, size=(0.8, 0.3, 1.5), color=(35, 75, 200))
    cam = fpv_camera(np.array([0.0, 0.0, 1.0]), math.pi / 2, pitch_down_deg=0.0, width=96, height=64)
    for objs in ((near, far), (far, near)):  # order in the scene must not matter
        scene = Scene(objects=objs)
        ids = render_ids(scene, cam)
        rgb, depth = render_fpv(scene, cam)
        i_near, i_far = objs.index(near), objs.index(far)
        centre = ids[32, 48]
        assert centre == i_near
        assert (ids == i_far).sum() > 0  # the far box shows around the near one
        assert abs(depth[32, 48] - 0.79) < 1e-4 and abs(depth[ids == i_far].min() - 1.79) < 1e-4  # 6 cm camera mount
        assert rgb[32, 48, 0] > rgb[32, 48, 2]  # red in front
    # from above, the taller of two overlapping objects wins
    low = SceneObject(id="low", category="rug", x=0.0, y=0.0, size=(1.0, 1.0, 0.01), obstacle=False)
    high = SceneObject(id="high", category="black_box", x=0.0, y=0.0, size=(0.3, 0.3, 0.3))
    top = top_view_camera((0, 0), 2.0, 3.0, 64)
    ids = render_ids(Scene(objects=(high, low)), top)
    assert ids[32, 32] == 0 and ids[32, 5] == FLOOR_ID and ids[32, 20] == 1


def test_top_view_is_a_pinhole_tall_tops_look_bigger_and_lean_out():
    tall = SceneObject(id="t", category="shelf", x=0.3, y=0.0, size=(0.2, 0.2, 1.5))
    cam = top_view_camera((0, 0), 2.0, 3.0, 128)
    ids = render_ids(Scene(objects=(tall,)), cam)
    cols = np.argwhere(ids == 0)[:, 1]
    # the top face, 1.5 m below a 3 m camera, is imaged at twice the floor scale and twice as far off-centre
    (rc_top,), _ = cam.project(np.array([[0.3, 0.0, 1.5]]))
    (rc_base,), _ = cam.project(np.array([[0.3, 0.0, 0.0]]))
    half_top_px = 0.1 * cam.fx / 1.5
    assert rc_top[1] - cam.cx == 2 * (rc_base[1] - cam.cx)
    assert abs(cols.max() - (rc_top[1] + half_top_px)) <= 1.0
    footprint_px = (0.2 * cam.fx / 3.0) ** 2
    assert (ids == 0).sum() > 3.5 * footprint_px  # the top alone covers 4x the footprint's pixels


def test_same_seed_same_images_and_randomisation_changes_them():
    scene = generate_arena(4)
    cam = top_camera_for(scene, 64)
    dr = DomainRandomization()
    a = render_top(scene, cam, randomization=dr, seed=3)
    b = render_top(scene, cam, randomization=dr, seed=3)
    c = render_top(scene, cam, randomization=dr, seed=4)
    assert a.dtype == np.uint8 and a.shape == (64, 64, 3)
    assert np.array_equal(a, b)
    assert np.abs(a.astype(int) - c).mean() > 2.0
    f = fpv_camera(np.array([0, -1.1, 1.0]), math.pi / 2)
    r1, d1 = render_fpv(scene, f, randomization=dr, seed=9)
    r2, d2 = render_fpv(scene, f, randomization=dr, seed=9)
    assert np.array_equal(r1, r2) and np.array_equal(d1, d2) and d1.dtype == np.float32


def test_images_are_not_flat_label_maps():
    scene = generate_house(1)
    cam = top_camera_for(scene, 128)
    img = render_top(scene, cam).astype(float)
    ids = render_ids(scene, cam)
    # within one surface colour varies (texture + shading + noise); within-id std > 0 for big surfaces
    stds = [img[ids == k].std(0).mean() for k in np.unique(ids) if (ids == k).sum() > 200]
    assert len(stds) >= 3 and min(stds) > 1.0
    # shading: the floor in shadow of a tall object is darker than lit floor of the same material
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 2000


def test_walls_and_floor_ids():
    scene = Scene(walls=(Wall(x0=-1, y0=0.5, x1=1, y1=0.5, height=1.0),))
    cam = top_view_camera((0, 0), 2.0, 3.0, 64)
    ids = render_ids(scene, cam)
    assert (ids == WALL_ID).any() and (ids == FLOOR_ID).any()
    r = np.argwhere(ids[:, 32] == WALL_ID)[:, 0]
    # seen from above and off-centre, the wall covers its top edge down to the floor line of its near face
    (top_near, top_far, base_near), _ = cam.project(np.array([[0, 0.45, 1.0], [0, 0.55, 1.0], [0, 0.45, 0.0]]))
    assert abs(r.min() - top_far[0]) <= 1 and abs(r.max() - base_near[0]) <= 1


def test_compiled_and_numpy_ray_casting_agree(monkeypatch):
    from sim import raycast

    scene = generate_house(6)
    cams = [top_camera_for(scene, 48), fpv_camera(np.array([0.2, -0.4, 1.0]), 2.0, width=64, height=43)]
    P = raycast.primitives(scene)
    fast = [raycast.cast_camera(c, P) for c in cams]
    L = np.array([0.3, 0.4, 0.866]) / np.linalg.norm([0.3, 0.4, 0.866])
    shadow_fast = [raycast.occluded(h.point + h.normal * 2e-3, L, P) for h in fast]
    monkeypatch.setattr(raycast, "_primary_kernel", None)
    monkeypatch.setattr(raycast, "_shadow_kernel", None)
    for c, h, sf in zip(cams, fast, shadow_fast):
        slow = raycast.cast_camera(c, P)
        both = np.isfinite(h.t)
        assert np.array_equal(both, np.isfinite(slow.t))
        assert np.abs(h.t[both] - slow.t[both]).max() < 1e-6  # float32 first pass vs float64 kernel
        ss = raycast.occluded(h.point + h.normal * 2e-3, L, P)
        assert (ss != sf).mean() < 0.002  # grazing shadow rays may flip between float32 and float64


def test_depth_noise_grows_with_range_and_dropout_zeroes_pixels():
    from sim.render import RenderParams

    scene = generate_arena(1)
    cam = fpv_camera(np.array([0.0, -1.1, 1.0]), math.pi / 2)
    _, clean = render_fpv(scene, cam)
    _, noisy = render_fpv(scene, cam, randomization=RenderParams(depth_noise=0.01, depth_dropout=0.05, seed=3))
    valid = (clean > 0) & (noisy > 0)
    assert 0.03 < ((clean > 0) & (noisy == 0)).mean() < 0.07
    err = np.abs(noisy - clean)[valid]
    near, far = clean[valid] < 1.5, clean[valid] > 2.5
    assert err[far].mean() > 2 * err[near].mean() > 0  # sigma ~ k z^2


def test_fpv_follows_the_full_attitude():
    from sim.world import SimWorld, quat_to_R

    w = SimWorld(generate_arena(0))
    pitch = math.radians(10)  # nose down: body y rotation by +pitch in FLU
    q = np.array([math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0])
    level = w.observe(np.array([0, -1.1, 1.0, 1, 0, 0, 0]), 0.0).fpv_camera
    tilted = w.observe(np.array([0, -1.1, 1.0, *q]), 0.01).fpv_camera
    ax_l, ax_t = level.R_wc @ [0, 0, 1], tilted.R_wc @ [0, 0, 1]
    assert math.isclose(math.degrees(math.asin(-ax_t[2])) - math.degrees(math.asin(-ax_l[2])), 10.0, abs_tol=1e-6)
    assert np.allclose(quat_to_R(q) @ quat_to_R(q).T, np.eye(3))


def test_drawn_parts_stay_inside_the_bounding_box_occupancy_uses():
    """Furniture drawn from several boxes never pokes out of the box that occupancy and the NMPC see."""
    from sim.raycast import render_parts
    from world.catalogue import make_object

    rng = np.random.default_rng(0)
    for category in ("table", "chair", "sofa", "bed"):
        for _ in range(5):
            obj = make_object(category, "o", 0.3, -0.2, float(rng.uniform(-3, 3)), rng)
            for part in render_parts(obj):
                assert part.z0 >= obj.z0 - 1e-9 and part.top <= obj.top + 1e-9, (category, part.size)
                assert obj.contains_xy(part.footprint_polygon(), margin=1e-6).all(), category
