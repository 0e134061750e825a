"""The synthetic camera against a real map: projection, occlusion, clipping, signals, weather,
the augmented and rear views, the top-down overlays.

Views are built by hand from the RoadMap of the session's light-controlled grid (no simulation
needed to place a car), so each test controls exactly what is in front of the camera.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import replace

import cv2
import numpy as np
import pytest
from conftest import controlled_lane

from datagen.camera import frame as frame_module
from datagen.camera.augment import CameraShift, draw_shift
from datagen.camera.camera import FRONT_CAMERA, REAR_CAMERA, CameraSpec
from datagen.camera.contact import contact_sheet
from datagen.camera.faces import GROUND, TREE
from datagen.camera.lighting import background
from datagen.camera.paint import CAR_PAINT, actor_colour
from datagen.camera.polygons import camera_polygons, clip_near, cull_circles, occluded
from datagen.camera.render import Renderer
from datagen.camera.scene import build_static_scene
from datagen.camera.topdown import PATH, render_topdown
from datagen.camera.weather import WEATHERS, Weather
from expert.geometry import point_along
from expert.world import ActorKind, Actors, EgoState, LaneKind, StaticObstacle, WorldView

RED, BLUE = (40, 40, 190), (170, 100, 40)  # BGR paints from CAR_PAINT


def paint_id(bgr: tuple[int, int, int]) -> str:
    """An actor id whose stable paint is `bgr`."""
    assert bgr in [tuple(int(c) for c in p) for p in CAR_PAINT]
    return next(f"car{i}" for i in range(10_000) if actor_colour(f"car{i}") == bgr)


@pytest.fixture(scope="module")
def roadmap(light_world):
    return light_world.map


@pytest.fixture(scope="module")
def renderer(roadmap):
    return Renderer(roadmap)


@pytest.fixture(scope="module")
def lane(roadmap):
    """A long right-most lane into a signalised junction."""
    return roadmap.lanes[controlled_lane(roadmap, roadmap.lane_signals)]


def pose_on(lane, s: float) -> tuple[float, float, float]:
    (x, y), yaw = point_along(lane.centre, s)
    return float(x), float(y), yaw


def ahead(pose, forward: float, left: float = 0.0) -> tuple[float, float]:
    x, y, yaw = pose
    return (
        x + forward * math.cos(yaw) - left * math.sin(yaw),
        y + forward * math.sin(yaw) + left * math.cos(yaw),
    )


def make_view(roadmap, pose, cars=(), obstacles=(), signal: str = "r") -> WorldView:
    """A snapshot with the ego at `pose`, cars (id, x, y, yaw) and every light showing `signal`."""
    x, y, yaw = pose
    ego = EgoState(x, y, yaw, 0.0, 0.0, 0.0, 0.0, 4.6, 1.9, 1.5)
    n = len(cars)
    vehicles = Actors.empty() if not n else Actors(
        ids=tuple(c[0] for c in cars),
        kinds=(ActorKind.CAR,) * n,
        xy=np.array([[c[1], c[2]] for c in cars], dtype=float),
        yaw=np.array([c[3] for c in cars], dtype=float),
        speed=np.zeros(n), accel=np.zeros(n),
        length=np.full(n, 4.6), width=np.full(n, 1.9), height=np.full(n, 1.5),
        braking=np.zeros(n, bool), signals=np.zeros(n, int),
    )  # fmt: skip
    signals = {tid: signal * len(tl.links) for tid, tl in roadmap.traffic_lights.items()}
    return WorldView(0.0, 0, 0.05, ego, vehicles, Actors.empty(), tuple(obstacles), signals, roadmap)


def pixel(spec: CameraSpec, ego_point) -> tuple[int, int]:
    uv, depth = spec.project_ego(np.array([ego_point], dtype=float))
    assert depth[0] > spec.near
    return int(round(uv[0, 0])), int(round(uv[0, 1]))


def is_road(bgr) -> bool:
    b, g, r = (int(c) for c in bgr)
    return max(b, g, r) - min(b, g, r) < 12 and 45 < (b + g + r) / 3 < 120


# --- the camera model ---------------------------------------------------------------------------------


def test_weather_presets_by_name_and_unknown_names_fail():
    assert tuple(Weather.preset(name).name for name in WEATHERS) == WEATHERS
    with pytest.raises(ValueError, match="snow"):
        Weather.preset("snow")


def test_pinhole_projection_puts_points_where_the_formula_says():
    spec = CameraSpec()  # 512x256, 110 deg, at (-1.5, 0, 2.0)
    f = 256 / math.tan(math.radians(55))
    assert spec.focal == pytest.approx(f)
    uv, depth = spec.project_ego(
        np.array([[20.0 - 1.5, 0.0, 2.0], [10.0 - 1.5, 2.0, 2.0], [10.0 - 1.5, 0.0, 0.0]])
    )
    assert depth == pytest.approx([20.0, 10.0, 10.0])
    assert uv[0] == pytest.approx([255.5, 127.5])  # on the optical axis: the image centre
    assert uv[1] == pytest.approx([255.5 - f * 2.0 / 10.0, 127.5])  # 2 m to the left at 10 m
    assert uv[2] == pytest.approx([255.5, 127.5 + f * 2.0 / 10.0])  # the ground, 2 m below the lens
    turned = CameraSpec(yaw=math.radians(30))
    point = [-1.5 + 10 * math.cos(math.radians(30)), 10 * math.sin(math.radians(30)), 2.0]
    assert turned.project_ego(np.array([point]))[0][0] == pytest.approx([255.5, 127.5])


def test_near_plane_clipping_keeps_the_visible_part_exactly():
    quad = np.array([[[-1.0, 0.0, -2.0], [1.0, 0.0, -2.0], [1.0, 0.0, 4.0], [-1.0, 0.0, 4.0]]])
    out = clip_near(quad.transpose(1, 2, 0), 0.5)[..., 0]  # vertex-major in and out
    assert out[:, 2].min() == pytest.approx(0.5) and out[:, 2].max() == pytest.approx(4.0)
    xz = out[:, [0, 2]]
    area = 0.5 * abs(np.dot(xz[:, 0], np.roll(xz[:, 1], -1)) - np.dot(xz[:, 1], np.roll(xz[:, 0], -1)))
    assert area == pytest.approx(2.0 * 3.5)  # the part in front of the plane, no more, no less


def test_polygons_behind_or_beside_the_camera_are_dropped_and_crossing_ones_clipped():
    spec = FRONT_CAMERA
    pose = spec.pose(0.0, 0.0, 0.0)  # camera at (-1.5, 0, 2) looking along +x
    behind = [[-10.0, -1, 0], [-10.0, 1, 0], [-8.0, 1, 0], [-8.0, -1, 0]]
    crossing = [[-10.0, -1, 0], [-10.0, 1, 0], [30.0, 1, 0], [30.0, -1, 0]]  # under the car to 30 m ahead
    far_left = [[5.0, 60, 0], [5.0, 62, 0], [7.0, 62, 0], [7.0, 60, 0]]
    [(polys, index, _, unclipped)] = camera_polygons(
        [np.array([behind, crossing, far_left], np.float32)], [pose], spec
    )
    assert index.tolist() == [1] and unclipped == 0
    px = polys[0] / 16.0
    assert px[:, 1].max() > spec.height  # reaches down past the bottom of the image...
    assert px[:, 1].min() == pytest.approx(spec.cy + spec.focal * 2 / 31.5, abs=0.1)  # ...from the far end


def test_buildings_hide_only_what_lies_wholly_behind_them():
    pose = FRONT_CAMERA.pose(0.0, 0.0, 0.0)
    foot = np.array([[[20.0, -10], [30.0, -10], [30.0, 10], [20.0, 10]]])  # 20 m wide, 10 m deep, ahead
    centre = np.array([[50.0, 0.0], [50.0, 30.0], [25.0, 0.0], [50.0, 0.0]])
    hidden = occluded(centre, np.array([1.0, 1.0, 1.0, 1.0]), np.array([1.5, 1.5, 1.5, 30.0]), foot,
                      np.array([12.0]), [pose])  # fmt: skip
    assert hidden.tolist() == [True, False, False, False]  # behind; beside; inside; taller than it


# --- what the renderer draws ---------------------------------------------------------------------------


@pytest.mark.e2e
def test_a_car_is_drawn_where_it_projects_and_hides_what_is_behind_it(roadmap, renderer, lane):
    pose = pose_on(lane, 40.0)
    red, blue = paint_id(RED), paint_id(BLUE)
    cars = [(red, *ahead(pose, 20.0), pose[2]), (blue, *ahead(pose, 26.0, 1.0), pose[2])]
    spec = FRONT_CAMERA
    img = renderer.render(make_view(roadmap, pose, cars), "clear", spec)
    # Points on the blue car's rear (2.3 m behind its centre): low and right of its centre, where the
    # line of sight meets the red car's painted back first; and its left end, past the red car.
    hidden = pixel(spec, (26.0 - 2.3, 0.3, 0.4))
    shown = pixel(spec, (26.0 - 2.3, 1.75, 0.4))
    b, g, r = (int(c) for c in img[hidden[1], hidden[0]])
    assert r > b + 60 and r > g + 60, img[hidden[1], hidden[0]]
    b, g, r = (int(c) for c in img[shown[1], shown[0]])
    assert b > r + 40, img[shown[1], shown[0]]
    alone = renderer.render(make_view(roadmap, pose, cars[1:]), "clear", spec)
    b, g, r = (int(c) for c in alone[hidden[1], hidden[0]])
    assert b > r + 40  # without the red car in front, that pixel shows the blue one


@pytest.mark.e2e
def test_a_wall_through_the_near_plane_is_clipped_not_dropped_or_flipped(roadmap, renderer, lane):
    pose = pose_on(lane, 60.0)
    x, y = ahead(pose, 0.0, 2.4)  # a 40 m wall beside the ego, from 20 m behind to 20 m ahead
    wall = StaticObstacle("wall", "box", x, y, pose[2], 40.0, 0.4, 3.0)
    spec = FRONT_CAMERA
    plain = renderer.render(make_view(roadmap, pose), "clear", spec).astype(int)
    walled = renderer.render(make_view(roadmap, pose, obstacles=[wall]), "clear", spec).astype(int)
    changed = np.abs(walled - plain).sum(axis=2) > 0
    cols = np.flatnonzero(changed.any(axis=0))
    assert changed[:, :20].mean() > 0.5  # it fills the left edge of the image top to bottom...
    assert cols.max() < spec.cx  # ...and nothing of it lands right of the centre


@pytest.mark.e2e
def test_a_signal_shows_its_state_in_the_lit_lamp_at_30_m(roadmap, renderer, lane):
    spec = FRONT_CAMERA
    pose = pose_on(lane, lane.length - 30.0 - spec.x)  # the camera 30 m before the stop line

    def strongest(img, channel):
        others = [c for c in range(3) if c != channel]
        return int((img[..., channel].astype(int) - img[..., others].max(axis=2)).max())

    # Look where the head beside this lane's stop line is: its pole 0.9 m right of the line's end.
    head = next(h for h in renderer.scene.heads if h.lane == lane.id)
    (cx, cy), (r0, r1) = (renderer.scene.centre[head.item, :2], (-16, 16))
    x, y, yaw = pose
    local = [
        (cx - x) * math.cos(yaw) + (cy - y) * math.sin(yaw),
        -(cx - x) * math.sin(yaw) + (cy - y) * math.cos(yaw),
    ]
    u, v = pixel(spec, (*local, 2.9))
    roi = (slice(max(0, v + r0), v + r1), slice(max(0, u + r0), u + r1))
    red = renderer.render(make_view(roadmap, pose, signal="r"), "clear", spec)[roi]
    green = renderer.render(make_view(roadmap, pose, signal="G"), "clear", spec)[roi]
    assert strongest(red, 2) > 150 and strongest(red, 1) < 60  # a bright red lamp, no green one
    assert strongest(green, 1) > 100 and strongest(green, 2) < 60


@pytest.mark.e2e
def test_night_is_darker_than_day_and_every_weather_renders(roadmap, renderer, lane):
    view = make_view(roadmap, pose_on(lane, 40.0), [(paint_id(RED), *ahead(pose_on(lane, 40.0), 15.0), 0.0)])
    luma = {}
    for name in WEATHERS:
        img = renderer.render(view, name)
        assert img.shape == (256, 512, 3) and img.dtype == np.uint8
        luma[name] = float(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).mean())
    assert luma["night"] < 0.45 * luma["clear"]
    assert luma["fog"] > luma["clear"]  # fog whitens the far field
    assert len({round(v) for v in luma.values()}) == len(WEATHERS)  # each weather looks different


@pytest.mark.e2e
def test_a_path_moved_into_the_augmented_frame_lies_on_the_drawn_road(roadmap, renderer, lane):
    pose = pose_on(lane, 60.0)
    view = make_view(roadmap, pose)
    path = np.column_stack([np.arange(20.0), np.zeros(20)])  # the lane centre ahead, in the ego frame
    for shift in (draw_shift(7), CameraShift(1.5, math.radians(20)), CameraShift(-1.5, math.radians(-20))):
        camera = shift.camera(FRONT_CAMERA)
        moved = shift.to_frame(path)
        uv, depth = FRONT_CAMERA.project_ego(moved)  # the label in the shifted camera's own frame
        uv2, _ = camera.project_ego(path)
        assert uv == pytest.approx(uv2)  # the same pixels as the shifted camera sees the path
        img = renderer.render(view, "clear", camera)
        inside = (depth > 1.0) & (uv[:, 0] >= 0) & (uv[:, 0] < 512) & (uv[:, 1] >= 0) & (uv[:, 1] < 256)
        assert inside.sum() >= 8
        px = np.rint(uv[inside]).astype(int)
        assert all(is_road(img[v, u]) for u, v in px), [img[v, u].tolist() for u, v in px]
        back = shift.from_frame(moved)
        assert back == pytest.approx(path)


def test_the_shift_is_drawn_per_seed_within_bounds():
    shifts = [draw_shift(s) for s in range(200)]
    assert draw_shift(5) == draw_shift(5) and draw_shift(5) != draw_shift(6)
    assert draw_shift(5, 1) == draw_shift(5, 1) and draw_shift(5, 1) != draw_shift(5, 0)  # per segment
    assert max(abs(s.lateral) for s in shifts) <= 1.5 and max(abs(s.yaw) for s in shifts) <= math.radians(20)
    assert max(abs(s.lateral) for s in shifts) > 1.3  # the whole range is used


@pytest.mark.e2e
def test_the_rear_view_sees_behind_and_the_front_view_does_not(roadmap, renderer, lane):
    pose = pose_on(lane, 60.0)
    behind = paint_id(RED)
    view = make_view(roadmap, pose, [(behind, *ahead(pose, -12.0), pose[2])])
    rear = renderer.render(view, "clear", REAR_CAMERA)
    assert rear.shape == (128, 256, 3)
    u, v = pixel(REAR_CAMERA, (-12.0 + 2.3, 0.0, 0.6))
    b, g, r = (int(c) for c in rear[v, u])
    assert r > b + 60
    assert renderer.stats.objects.get("vehicle") == 1
    renderer.render(view, "clear", FRONT_CAMERA)
    assert "vehicle" not in renderer.stats.objects


@pytest.mark.e2e
def test_the_cameras_of_a_frame_rendered_together_look_as_rendered_alone(roadmap, renderer, lane):
    """`render_views` shares the frame's face table between its cameras; each image must still be
    that camera's own: its own culling, billboards turned to it, and a truck crossing between the
    two front cameras' lines of sight (its cab drawn last from one side, its box from the other)."""
    pose = pose_on(lane, 60.0)
    cars = [("ahead", *ahead(pose, 12.0), pose[2]), ("truck", *ahead(pose, 16.0, 0.5), pose[2] + math.pi / 2),
            ("behind", *ahead(pose, -10.0), pose[2])]  # fmt: skip
    view = make_view(roadmap, pose, cars)
    trucks = replace(view.vehicles, kinds=(ActorKind.CAR, ActorKind.TRUCK, ActorKind.CAR),
                     length=np.array([4.6, 9.0, 4.6]), height=np.array([1.5, 3.2, 1.5]))  # fmt: skip
    view = replace(view, vehicles=trucks)
    cameras = (FRONT_CAMERA, CameraShift(1.5, math.radians(20)).camera(FRONT_CAMERA), REAR_CAMERA)
    for weather in ("clear", "night"):
        together = renderer.render_views(view, weather, cameras)
        first = renderer.stats.objects
        alone = [renderer.render(view, weather, camera) for camera in cameras]
        for a, b in zip(together, alone, strict=True):
            assert np.array_equal(a, b)
        assert not np.array_equal(together[0], together[1])
    renderer.render(view, "night", FRONT_CAMERA)
    assert first == renderer.stats.objects  # stats describe the first camera's image
    assert first.get("vehicle") == 2


@pytest.mark.e2e
def test_cameras_that_see_nothing_draw_the_bare_sky_and_ground(roadmap, renderer):
    """Far off the map, a frame's cameras have no face to draw (every table empty, for one lens and
    for two): each image is its bare background (in clear weather; at night with the headlights'
    ground pass, as when drawn alone)."""
    far = make_view(roadmap, (5000.0, -5000.0, 0.3))
    cameras = (FRONT_CAMERA, CameraShift(1.0, 0.1).camera(FRONT_CAMERA), REAR_CAMERA)
    for image, camera in zip(renderer.render_views(far, "clear", cameras), cameras, strict=True):
        assert np.array_equal(image, background(camera, Weather.preset("clear")))
        assert renderer.stats.faces == 0
    at_night = renderer.render_views(far, "night", cameras)
    for image, camera in zip(at_night, cameras, strict=True):
        assert np.array_equal(image, renderer.render(far, "night", camera))
        assert renderer.stats.faces == 0


@pytest.mark.e2e
def test_a_frame_drawn_from_the_items_near_it_looks_as_drawn_from_the_whole_map(roadmap, lane, monkeypatch):
    """A frame draws from the static items near its cameras (the first camera's grid cell widened by
    the far plane); leaving out the rest of the map must change no pixel. Frames along a lane,
    across grid cells, looking every way, with the three cameras of a collect frame, against a
    renderer made to draw from the whole map."""
    cameras = (FRONT_CAMERA, CameraShift(-1.5, math.radians(-20)).camera(FRONT_CAMERA), REAR_CAMERA)
    views = []
    for k, s in enumerate(np.arange(5.0, 140.0, 9.0)):
        x, y, yaw = pose_on(lane, float(s))
        pose = (x, y, yaw + k * math.pi / 2)
        views.append(make_view(roadmap, pose, [(f"car{k}", *ahead(pose, 14.0), pose[2])], signal="g"))
    near = Renderer(roadmap)
    local = [
        near.render_views(view, "night" if k % 3 == 0 else "clear", cameras) for k, view in enumerate(views)
    ]
    assert len(near.tables._locals) >= 3 and None not in near.tables._locals
    assert all(len(c.scene.kind) < len(near.scene.kind) for c in near.tables._locals.values())
    monkeypatch.setattr(frame_module, "LOCAL_SPREAD", -1.0)  # no camera is that close: the whole map
    whole = Renderer(roadmap)
    for k, (view, images) in enumerate(zip(views, local, strict=True)):
        for a, b in zip(
            images, whole.render_views(view, "night" if k % 3 == 0 else "clear", cameras), strict=True
        ):
            assert np.array_equal(a, b)
    assert list(whole.tables._locals) == [None]


@pytest.mark.e2e
def test_the_items_near_a_cell_hold_every_item_a_camera_near_it_can_keep(roadmap):
    """The cull of a camera up to LOCAL_SPREAD from the first camera (which lies in the cell) keeps
    nothing outside the cell's local scene: cameras anywhere on the map, looking every way, the
    second exactly LOCAL_SPREAD away."""
    renderer = Renderer(roadmap)
    scene = renderer.scene
    xmin, ymin, xmax, ymax = roadmap.bounds
    rng = np.random.default_rng(3)
    for _ in range(300):
        x, y, yaw, turn, away = rng.uniform(
            (xmin, ymin, -math.pi, -math.pi, -math.pi), (xmax, ymax, math.pi, math.pi, math.pi)
        )
        first = FRONT_CAMERA.pose(x, y, yaw)
        other = FRONT_CAMERA.pose(x + frame_module.LOCAL_SPREAD * math.cos(away),
                                  y + frame_module.LOCAL_SPREAD * math.sin(away), yaw + turn)  # fmt: skip
        local = renderer.tables.near((FRONT_CAMERA, FRONT_CAMERA), [first, other]).scene
        near = {(float(c[0]), float(c[1]), float(r)) for c, r in zip(local.centre, local.radius, strict=True)}
        for pose in (first, other):
            kept = cull_circles(scene.centre[:, :2], scene.radius, [pose], FRONT_CAMERA, reach=scene.reach)[0]
            for c, r in zip(scene.centre[kept], scene.radius[kept], strict=True):
                assert (float(c[0]), float(c[1]), float(r)) in near


@pytest.mark.e2e
def test_frames_are_deterministic_and_colours_stable_per_actor(roadmap, renderer, lane):
    pose = pose_on(lane, 40.0)
    cars = [("a", *ahead(pose, 10.0), pose[2]), ("b", *ahead(pose, 20.0, 3.5), pose[2])]
    first = renderer.render(make_view(roadmap, pose, cars), "rain")
    again = Renderer(roadmap).render(make_view(roadmap, pose, cars), "rain")
    assert np.array_equal(first, again)
    assert len({actor_colour(f"v{i}") for i in range(50)}) > 5


def test_an_actors_colour_does_not_depend_on_the_process():
    """The paint comes from a hash of the id that Python's per-process string salt leaves alone, so
    a shard collected in another worker paints the same car the same."""
    code = "from datagen.camera.paint import actor_colour; print(actor_colour('car.17'))"
    colours = {
        subprocess.run(
            [sys.executable, "-c", code],
            env={**os.environ, "PYTHONHASHSEED": seed},
            capture_output=True,
            text=True,
            check=True,
        ).stdout  # fmt: skip
        for seed in ("1", "2")
    }
    assert colours == {f"{actor_colour('car.17')}\n"}


@pytest.mark.e2e
def test_larger_images_and_other_mounts_render(roadmap, renderer, lane):
    view = make_view(roadmap, pose_on(lane, 40.0))
    big = renderer.render(view, "clear", CameraSpec(1024, 512))
    low = renderer.render(view, "clear", CameraSpec(512, 256, pitch=math.radians(-10), z=3.0))
    assert big.shape == (512, 1024, 3) and low.shape == (256, 512, 3)
    sky = renderer.render(view, "clear").astype(int)[:20].mean()
    assert low.astype(int)[:20].mean() != pytest.approx(sky, abs=1.0)  # looking down: less sky on top


@pytest.mark.e2e
def test_scenery_is_the_same_every_time_and_stands_off_the_paved_area(roadmap, renderer):
    again = build_static_scene(roadmap)
    scene = renderer.scene
    assert np.array_equal(again.faces.f, scene.faces.f) and np.array_equal(again.centre, scene.centre)
    assert scene.counts["building"] > 20 and scene.counts["tree"] > 50
    feet = [cv2.convexHull(f.astype(np.float32)) for f in scene.occluders.foot]
    trees = scene.centre[scene.kind == TREE, :2]
    for lane in roadmap.lanes.values():
        if lane.kind in (LaneKind.DRIVING, LaneKind.SIDEWALK) and lane.junction is None:
            length = np.linalg.norm(np.diff(lane.centre, axis=0), axis=1).sum()
            for s in np.arange(0.0, length, 2.0):
                (x, y), _ = point_along(lane.centre, s)
                assert all(
                    cv2.pointPolygonTest(f, (float(x), float(y)), True) < -lane.width / 2 for f in feet
                )
                assert np.hypot(*(trees - (x, y)).T).min() > lane.width / 2
    assert (scene.kind == GROUND).sum() > 100


# --- the debug views ----------------------------------------------------------------------------------


@pytest.mark.e2e
def test_topdown_crops_around_the_ego_and_draws_the_path(roadmap, lane):
    pose = pose_on(lane, 40.0)
    view = make_view(roadmap, pose)
    full = render_topdown(view)
    xmin, ymin, xmax, ymax = roadmap.bounds
    assert full.shape[:2] == (int((ymax - ymin + 20) * 1.5), int((xmax - xmin + 20) * 1.5))
    path = np.array([ahead(pose, s) for s in range(0, 25)])
    crop = render_topdown(view, 8.0, window=60.0, path=path)
    assert crop.shape == (480, 480, 3)
    x, y = path[20]
    u, v = int(round((x - (pose[0] - 30)) * 8)), int(round(((pose[1] + 30) - y) * 8))
    assert np.abs(crop[v, u].astype(int) - PATH).sum() < 40


def test_contact_sheet_lays_out_labelled_tiles():
    tiles = [(f"t{i}", np.full((256, 512, 3), 40 * i, np.uint8)) for i in range(5)] + [
        ("rear", np.zeros((128, 256, 3), np.uint8))
    ]
    sheet = contact_sheet(tiles, columns=3)
    assert sheet.shape[1] == 3 * 512 + 4 * 4 and sheet.shape[0] > 2 * 256
    assert (sheet == 160).all(axis=2).sum() >= 512 * 256  # tile 4 is there, whole
