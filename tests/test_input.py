"""The window's input handling as pure functions: keys -> push acceleration, camera orbit / zoom, pick ray.

Oracles come from Taichi's own camera (``ti.ui.Camera`` view and projection matrices, the ones GGUI draws
with), not from the functions under test: the view matrix's columns are the camera's right / up / backward
axes, and projecting a point with it gives the screen position a click on that point has.
"""

import itertools
import math

import numpy as np
import pytest
import taichi as ti

from crushfx.render import input as inp

POS = np.array([0.35, 0.25, 0.45])
LOOK = np.array([0.0, 0.02, 0.0])
FOV = 45.0
SIZE = (960, 540)
EPS = 1e-6  # float64 vector algebra on O(1) numbers; Taichi's matrices are float32 (1e-7 relative), so 1e-6


def taichi_camera(pos=POS, look=LOOK, fov=FOV, up=(0.0, 1.0, 0.0)):
    cam = ti.ui.Camera()
    cam.position(*pos)
    cam.lookat(*look)
    cam.up(*up)
    cam.fov(fov)
    view = np.array(cam.get_view_matrix(), float)  # row-vector convention: clip = p @ V @ P
    proj = np.array(cam.get_projection_matrix(SIZE[0] / SIZE[1]), float)
    return view, proj


def project(points, view, proj):
    """World points (N, 3) -> cursor coordinates (N, 2) in [0, 1]^2, origin bottom-left (GGUI's convention)."""
    h = np.c_[points, np.ones(len(points))] @ view @ proj
    ndc = h[:, :2] / h[:, 3:4]
    return 0.5 * (ndc + 1.0)


def ground(v):
    v = np.array(v, float)
    v[1] = 0.0
    return v / np.linalg.norm(v)


def test_d_pushes_along_camera_right_on_the_ground():
    view, _ = taichi_camera()
    right = view[:3, 0]  # the camera's right axis, as GGUI renders it
    assert abs(right[1]) < EPS  # a level camera's right axis already lies in the ground plane
    a = inp.push_acceleration({"d"}, POS, LOOK, 7.0)
    np.testing.assert_allclose(a, 7.0 * right, atol=7.0 * EPS)
    np.testing.assert_allclose(inp.push_acceleration({"a"}, POS, LOOK, 7.0), -7.0 * right, atol=7.0 * EPS)


def test_w_pushes_forward_projected_on_the_ground():
    view, _ = taichi_camera()
    forward = ground(-view[:3, 2])  # GGUI looks down -z of view space
    a = inp.push_acceleration(["w"], POS, LOOK, 3.0)
    np.testing.assert_allclose(a, 3.0 * forward, atol=3.0 * EPS)
    assert abs(a[1]) == 0.0  # no vertical part although the camera looks down
    np.testing.assert_allclose(inp.push_acceleration(["s"], POS, LOOK, 3.0), -3.0 * forward, atol=3.0 * EPS)


def test_q_e_are_vertical_and_opposite_keys_cancel():
    np.testing.assert_allclose(inp.push_acceleration({"e"}, POS, LOOK, 2.0), [0.0, 2.0, 0.0], atol=EPS)
    np.testing.assert_allclose(inp.push_acceleration({"q"}, POS, LOOK, 2.0), [0.0, -2.0, 0.0], atol=EPS)
    for pair in ({"a", "d"}, {"w", "s"}, {"q", "e"}, {"w", "a", "s", "d", "q", "e"}):
        assert np.all(inp.push_acceleration(pair, POS, LOOK, 5.0) == 0.0), pair
    assert np.all(inp.push_acceleration(set(), POS, LOOK, 5.0) == 0.0)


def test_every_key_combination_has_the_configured_magnitude():
    view, _ = taichi_camera()
    axes = {"d": view[:3, 0], "a": -view[:3, 0], "w": ground(-view[:3, 2]), "s": -ground(-view[:3, 2]),
            "e": np.array([0.0, 1.0, 0.0]), "q": np.array([0.0, -1.0, 0.0])}
    for n in range(1, 7):
        for keys in itertools.combinations("wasdqe", n):
            expected = sum(axes[k] for k in keys)
            a = inp.push_acceleration(keys, POS, LOOK, 4.0)
            if np.linalg.norm(expected) < 1e-9:
                assert np.all(a == 0.0), keys
            else:
                np.testing.assert_allclose(a, 4.0 * expected / np.linalg.norm(expected), atol=4.0 * EPS)
                assert math.isclose(np.linalg.norm(a), 4.0, rel_tol=1e-12), keys


def test_pick_ray_through_screen_centre_is_the_view_direction():
    view, _ = taichi_camera()
    origin, d = inp.pick_ray((0.5, 0.5), SIZE, POS, LOOK, fov=FOV)
    np.testing.assert_allclose(origin, POS)
    np.testing.assert_allclose(d, -view[:3, 2], atol=EPS)
    np.testing.assert_allclose(d, (LOOK - POS) / np.linalg.norm(LOOK - POS), atol=1e-12)


@pytest.mark.parametrize("height", [1.0, -1.0])
def test_a_camera_looking_straight_down_or_up_has_a_screen_up_and_w_pushes_toward_it(height):
    """A top-down (or bottom-up) view: world up is along the view, which gave GGUI no up vector (a blank frame)
    and pick_ray a zero-length right axis. screen_up is then the ground forward that W pushes along: a point a
    little along W's push projects above the screen centre, and the ray through a cursor above the centre leans
    that way too."""
    pos, look = np.array([0.0, height, 0.0]), np.zeros(3)
    up = inp.screen_up(pos, look)
    w = inp.push_acceleration({"w"}, pos, look, 1.0)
    np.testing.assert_allclose(up, w, atol=1e-12)
    assert abs(float(np.dot(up, [0.0, 1.0, 0.0]))) < 1e-12
    view, proj = taichi_camera(pos, look, up=up)
    centre, ahead = project(np.array([look, look + 0.01 * w]), view, proj)
    np.testing.assert_allclose(centre, [0.5, 0.5], atol=EPS)
    assert ahead[1] > 0.5 + 1e-3 and abs(ahead[0] - 0.5) < EPS
    _, d = inp.pick_ray((0.5, 0.9), SIZE, pos, look, fov=FOV)
    assert float(np.dot(d, w)) > 0.1
    np.testing.assert_allclose(inp.screen_up(POS, LOOK), [0.0, 1.0, 0.0])  # any other view keeps the world's up


def fibonacci_sphere(n, radius, centre):
    k = np.arange(n) + 0.5
    polar = np.arccos(1.0 - 2.0 * k / n)
    azimuth = math.pi * (1.0 + 5.0**0.5) * k
    unit = np.c_[np.cos(azimuth) * np.sin(polar), np.cos(polar), np.sin(azimuth) * np.sin(polar)]
    return centre + radius * unit


def test_ray_through_a_projected_particle_picks_it():
    view, proj = taichi_camera()
    points = fibonacci_sphere(400, 0.05, LOOK)
    spacing = 0.05 * math.sqrt(4.0 * math.pi / 400)  # mean distance between neighbours on the sphere
    facing = (points - LOOK) @ (POS - LOOK) / np.linalg.norm(POS - LOOK) > 0.3 * 0.05  # the visible cap
    cursors = project(points, view, proj)
    picked = 0
    for k in np.nonzero(facing)[0]:
        origin, d = inp.pick_ray(cursors[k], SIZE, POS, LOOK, fov=FOV)
        t, perp = inp.ray_distances(points[k : k + 1], origin, d)
        assert perp[0] < 1e-6 * t[0]  # the ray passes through the particle (float32 projection round-off)
        assert inp.nearest_on_ray(points, origin, d, radius=spacing, layer=0.05) == k  # layer: the radius
        picked += 1
    assert picked > 50


def test_a_ray_that_misses_picks_nothing():
    points = fibonacci_sphere(200, 0.05, LOOK)
    origin, d = inp.pick_ray((0.02, 0.98), SIZE, POS, LOOK, fov=FOV)  # the top-left corner: empty space
    assert inp.nearest_on_ray(points, origin, d, radius=0.01) == -1
    origin, d = inp.pick_ray((0.5, 0.5), SIZE, POS, LOOK, fov=FOV)
    assert inp.nearest_on_ray(points, origin, -d, radius=0.01) == -1  # everything is behind this ray


def test_grazing_ray_picks_the_front_not_the_back():
    # Two particles on the view line: the one nearer the camera is picked even though the far one is on the ray.
    origin, d = inp.pick_ray((0.5, 0.5), SIZE, POS, LOOK, fov=FOV)
    offset = np.cross(d, [0.0, 1.0, 0.0])
    offset *= 0.004 / np.linalg.norm(offset)
    points = np.array([origin + 0.4 * d + offset, origin + 0.6 * d])
    assert inp.nearest_on_ray(points, origin, d, radius=0.005) == 0
    assert inp.nearest_on_ray(points, origin, d, radius=0.005, layer=0.3) == 1  # one layer: the closer to the ray


@pytest.mark.parametrize("yaw, pitch", [(0.3, 0.0), (-1.2, 0.4), (2.0, -0.7), (0.0, 3.0), (5.0, -3.0)])
def test_orbit_keeps_the_distance_to_lookat(yaw, pitch):
    cam = inp.OrbitCamera(POS.copy(), LOOK.copy(), FOV)
    r0 = cam.distance
    cam.orbit(yaw, pitch)
    assert math.isclose(cam.distance, r0, rel_tol=1e-12)
    np.testing.assert_array_equal(cam.lookat, LOOK)
    # Pitch is clamped short of the pole, so the view direction never becomes parallel to up.
    v = (cam.lookat - cam.position) / cam.distance
    assert abs(v[1]) <= 1.0 - 1e-4


def test_orbit_yaw_is_a_rotation_about_up():
    p = inp.orbit(POS, LOOK, 2.0 * math.pi, 0.0)
    np.testing.assert_allclose(p, POS, atol=1e-12)
    p = inp.orbit(POS, LOOK, math.pi, 0.0)  # half a turn: mirrored through the vertical axis of lookat
    np.testing.assert_allclose(p - LOOK, [-(POS - LOOK)[0], (POS - LOOK)[1], -(POS - LOOK)[2]], atol=1e-12)


def test_zoom_scales_the_distance_along_the_view_line():
    cam = inp.OrbitCamera(POS.copy(), LOOK.copy(), FOV)
    r0 = cam.distance
    d0 = (cam.position - cam.lookat) / r0
    cam.zoom(0.5)
    assert math.isclose(cam.distance, 0.5 * r0, rel_tol=1e-12)
    np.testing.assert_allclose((cam.position - cam.lookat) / cam.distance, d0, atol=1e-12)
    cam.zoom(1e-9)
    assert math.isclose(cam.distance, 1e-3, rel_tol=1e-9)  # never through lookat


def test_arrow_keys_move_camera_and_lookat_together_on_the_ground():
    p, look = inp.move(POS, LOOK, forward=0.1, right=-0.05)
    np.testing.assert_allclose(p - POS, look - LOOK, atol=1e-15)
    assert (p - POS)[1] == 0.0
    assert math.isclose(np.linalg.norm(p - POS), math.hypot(0.1, 0.05), rel_tol=1e-12)


def test_follow_translates_the_camera_with_the_centre_of_mass_except_while_dragging():
    """F (input.follow, once a frame): the camera and lookat move by the centre of mass's change since the last
    frame; while a particle is dragged they stay, and the frame after the release moves by the change since the last
    frame only; a non-finite centre, or a move past the limit (a diverged state), moves nothing."""
    cam = inp.OrbitCamera(np.array([0.0, 1.0, 2.0]), np.zeros(3))
    last = inp.follow(cam, [0.1, 0, 0], np.zeros(3), False, 1.0)  # followed: +0.1 in x
    np.testing.assert_array_equal(cam.lookat, [0.1, 0, 0])
    np.testing.assert_array_equal(cam.position - cam.lookat, [0, 1, 2])  # a translation
    last = inp.follow(cam, [0.1, 0.2, 0], last, True, 1.0)  # dragged: the camera stays
    np.testing.assert_array_equal(cam.lookat, [0.1, 0, 0])
    last = inp.follow(cam, [0.4, 0.2, 0], last, False, 1.0)  # released: +0.3 in x since the last frame, not +0.2 y
    np.testing.assert_allclose(cam.lookat, [0.4, 0, 0], atol=1e-15)
    last = inp.follow(cam, [np.nan, 0, 0], last, False, 1.0)  # not finite: nothing
    np.testing.assert_allclose(cam.lookat, [0.4, 0, 0], atol=1e-15)
    last = inp.follow(cam, [0.5, 0.2, 0], last, False, 1.0)  # finite again: from the last finite centre
    np.testing.assert_allclose(cam.lookat, [0.5, 0, 0], atol=1e-15)
    np.testing.assert_allclose(cam.position, [0.5, 1, 2], atol=1e-15)
    last = inp.follow(cam, [1e20, 0.2, 0], last, False, 1.0)  # diverged: past the limit, not followed
    last = inp.follow(cam, [0.5, 0.2, 0], last, False, 1.0)  # reset (R): back, and the camera where it was
    np.testing.assert_allclose(cam.lookat, [0.5, 0, 0], atol=1e-15)
    np.testing.assert_allclose(cam.position, [0.5, 1, 2], atol=1e-15)


def test_the_panel_keeps_its_first_size_in_pixels_when_the_window_is_resized():
    """A window audit: GGUI keeps a sub-window's pixels (0.32 x 960 = 307 px) when the window shrinks to 640 px, so
    the panel then covers 0.48 of it; the test by fractions let clicks at 0.33-0.46 pick particles behind it."""
    rect, first = (0.0, 0.0, 0.32, 1.0), (960, 540)
    assert inp.on_panel(rect, (0.31, 0.5)) and not inp.on_panel(rect, (0.33, 0.5))  # not resized
    assert inp.on_panel(rect, (0.45, 0.5), (640, 360), first) and not inp.on_panel(rect, (0.49, 0.5), (640, 360), first)
    assert not inp.on_panel(rect, (0.25, 0.5), (1920, 1080), first)  # a larger window: the panel is 0.16 of it
