"""The silhouette radius: what a cylinder shows across its cameras' lines of sight, whatever the depth noise."""

from __future__ import annotations

import numpy as np
import pytest
from stereo_frames import plan_clean_stereo_frame

from agents.camera import intrinsics_for
from schemas.messages import ShapeKind
from services.planner import PlannerConfig, fit_pipe
from services.planner.silhouette import camera_views, silhouette

R = 0.0375


def _seen(n: int, r: float = R, depth_sigma: float = 0.0, flatten: float = 1.0, hide: float = 0.0, seed: int = 0):
    """(points, camera) of a pipe along x at 2 m in front of a camera at the origin looking along +z: pixels
    evenly across its silhouette (lateral y uniform), depth along each ray with noise ``depth_sigma``, the
    depth profile across the pipe scaled by ``flatten`` (a stereo matcher's smoothing), the part of the width
    with y < -r + hide hidden."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, n)
    y = rng.uniform(-r + hide, r, n)
    z_axis = 2.0
    z = z_axis - flatten * np.sqrt(r * r - y * y)
    p = np.column_stack([x, y, z])
    u = p / np.linalg.norm(p, axis=1)[:, None]
    p = p + u * rng.normal(0.0, depth_sigma, n)[:, None]  # noise along the rays only
    return p, np.zeros(3)


def test_the_silhouette_radius_ignores_depth_noise_as_large_as_the_radius():
    p, cam = _seen(3000, depth_sigma=R)
    sil = silhouette(np.array([0.0, 0.0, 2.0]), np.array([1.0, 0.0, 0.0]), R, p, np.broadcast_to(cam, p.shape))
    assert sil is not None and abs(sil.radius - R) < 0.002 and sil.offset < 0.002


def test_a_camera_inside_the_bore_sees_no_silhouette():
    rng = np.random.default_rng(1)
    a, x = rng.uniform(0, 2 * np.pi, 500), rng.uniform(-1, 1, 500)
    p = np.column_stack([x, 0.2 * np.cos(a), 0.2 * np.sin(a)])
    assert silhouette(np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.2, p, np.zeros_like(p)) is None


def test_a_flattened_depth_profile_is_fitted_with_the_silhouette_radius():
    """Depth across the pipe at 60 % of its true relief (the depth fit comes out far too wide): the radius is
    the silhouette's, the note says so, and without the check the fit is wrong."""
    p, cam = _seen(6000, depth_sigma=0.002, flatten=0.6)
    plain = fit_pipe(p, PlannerConfig(silhouette_tolerance=None), origins=cam)
    checked = fit_pipe(p, PlannerConfig(), origins=cam)
    assert plain.radius > R + 0.01, 1000 * plain.radius
    assert checked.shape == ShapeKind.CYLINDER and abs(checked.radius - R) < 0.002, 1000 * checked.radius
    assert "silhouette" in checked.note and f"{1000 * plain.radius:.1f}" in checked.note


def test_a_partly_hidden_pipe_keeps_its_depth_fit():
    """A third of the width hidden: the silhouette is narrower and off the axis, so it is not used."""
    p, cam = _seen(6000, depth_sigma=0.001, hide=0.7 * R)
    m = fit_pipe(p, PlannerConfig(), origins=cam)
    assert m.shape == ShapeKind.CYLINDER and abs(m.radius - R) < 0.002 and m.note == "", m.note


@pytest.mark.slow
def test_a_stereo_frame_at_one_metre_gives_the_radius_its_silhouette_shows():
    """The simulator's stereo camera (SGBM) at 1 m: the matcher flattens the pipe's depth profile and the ray
    fit comes out ~16 mm wide; end to end (render -> perception -> plan) the radius is within 2 mm."""
    sc, res = plan_clean_stereo_frame(1.0)
    assert res.candidates and abs(res.pipe.radius - sc.pipe.outer_diameter / 2) < 0.002, res.pipe.note
    assert "silhouette" in res.pipe.note
    # a radius read off a stereo outline is in doubt by the matcher's 2 px of edge at the pipe's ~1 m
    fx = intrinsics_for("640x480").fx
    assert res.pipe.radius_doubt == pytest.approx(2.0 * 1.0 / fx, rel=0.15)


def test_the_pixel_angle_is_read_off_the_rays_of_a_rendered_frame():
    """The fast camera's frame of the clean tank, 640x480 and 1280x720: the angle from a ray to its nearest
    neighbour's, on the patch of rays round the camera's mean ray, is the pinhole's angle between neighbouring
    pixels there (1 / fx at the image centre, less off it), whatever the pipe's slant; two cameras are measured
    apart."""
    from agents import camera as cam
    from agents.scene import SCENARIOS, build_tank
    from services.perception.pipeline import perceive_clouds
    from services.planner.fit import pixel_angles

    sc = SCENARIOS["clean"]
    tank = build_tank(sc)
    T = sc.T_world_camera()
    clouds = []
    for k, res in enumerate(("640x480", "1280x720")):
        intr = intrinsics_for(res)
        f = cam.render(tank, T, intr, sc.water, 0, camera="fast")
        clouds.append(cam.camera_cloud_message(f, f"v{k}", T, intr, stamp=1, seq=0))
    for c, res in zip(clouds, ("640x480", "1280x720"), strict=True):
        pc = perceive_clouds([c])
        assert pc.found, pc.reason
        p = pc.points.xyz()
        a = pixel_angles(p, pc.ray_origins())
        u = p - T[:3, 3]
        u /= np.linalg.norm(u, axis=1)[:, None]
        mean = u.mean(axis=0)
        centre = T[:3, 3] + mean / np.linalg.norm(mean)  # a point on the mean ray, where the patch is
        assert np.median(a) == pytest.approx(_pinhole_angles(centre[None], T, intrinsics_for(res))[0], rel=0.03)
    # the same frame again from a camera a metre away: its rays are the first's, so taken as one camera every
    # ray would have a twin at angle 0; measured apart, each camera's is the frame's own
    pc = perceive_clouds(clouds[:1])
    p, o = pc.points.xyz(), pc.ray_origins()
    shift = np.array([1.0, 0.0, 0.0])
    a = pixel_angles(np.vstack([p, p + shift]), np.vstack([o, o + shift]))
    one = float(np.median(pixel_angles(p, o)))
    assert one > 0
    assert np.median(a[: p.shape[0]]) == pytest.approx(one) and np.median(a[p.shape[0] :]) == pytest.approx(one)


def test_a_thinned_cloud_s_pixel_angle_is_its_rays_spacing_over_the_thinning_step():
    """Perception judges clusters on every s-th row and column of the image: their rays are s pixels apart, and
    ``ray_step`` gives the pixel back (the stereo relief in disparity, the outline doubt depend on it)."""
    from services.planner.silhouette import pixel_angles

    fx = 460.0
    u, v = np.meshgrid(np.arange(-120.0, 120.0), np.arange(-40.0, 40.0))
    rays = np.column_stack([u.ravel() / fx, v.ravel() / fx, np.ones(u.size)])
    p, o = 2.0 * rays, np.zeros((u.size, 3))
    grid = ((u.ravel() % 3 == 0) & (v.ravel() % 3 == 0))
    full = float(np.median(pixel_angles(p, o)))
    assert full == pytest.approx(1.0 / fx, rel=0.01)
    assert float(np.median(pixel_angles(p[grid], o[grid]))) == pytest.approx(3.0 / fx, rel=0.03)
    assert float(np.median(pixel_angles(p[grid], o[grid], ray_step=3.0))) == pytest.approx(full, rel=0.03)


def _pinhole_angles(p: np.ndarray, T_world_camera: np.ndarray, intr) -> np.ndarray:
    """(N,) the smaller of the angles between the pixel ray through each world point and its horizontal and
    vertical neighbours' rays, for a pinhole camera of intrinsics ``intr`` at ``T_world_camera``."""
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    q = (p - t) @ R
    u, v = intr.fx * q[:, 0] / q[:, 2] + intr.cx, intr.fy * q[:, 1] / q[:, 2] + intr.cy

    def ray(uu: np.ndarray, vv: np.ndarray) -> np.ndarray:
        r = np.column_stack([(uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy, np.ones_like(uu)])
        return r / np.linalg.norm(r, axis=1)[:, None]

    r0 = ray(u, v)
    ang = [np.arccos(np.clip(np.einsum("ij,ij->i", r0, ray(u + du, v + dv)), -1, 1)) for du, dv in ((1, 0), (0, 1))]
    return np.minimum(*ang)


@pytest.mark.slow
@pytest.mark.parametrize("seeds", [(0, 1), (1, 1001)])
def test_a_thick_post_whose_noisy_depth_fit_passes_the_prior_is_refused_by_its_silhouette(seeds):
    """The occluded scenario from 4 m, two vehicles: at that range the depth fit makes the 80 mm post a 55 mm
    cylinder, inside the radius prior (22-50 mm, +15 %), and it outscored the pipe; its silhouette is ~75 mm.
    Seeds (1, 1001), the accuracy matrix's frame: the post refused whole, a straight stretch cut out of it
    showed a 56 mm silhouette, inside the prior, and was taken for the pipe."""
    from agents import camera as cam
    from agents.scene import SCENARIOS, build_tank, camera_pose
    from services.perception.pipeline import perceive_clouds
    from services.planner.cylinder import radial_distance

    sc = SCENARIOS["occluded"]
    tank = build_tank(sc)
    c, d = np.asarray(sc.pipe.center), np.asarray(sc.pipe.axis) / np.linalg.norm(sc.pipe.axis)
    clouds = []
    for k, (vehicle, yaw, pitch) in enumerate(
        [("alpha", sc.camera_yaw, sc.camera_pitch), ("beta", float(np.arctan2(d[1], d[0])), np.deg2rad(20.0))]
    ):
        forward = camera_pose((0.0, 0.0, 0.0), yaw, pitch)[:3, 2]
        T = camera_pose(tuple(c - 4.0 * forward), yaw, pitch)
        f = cam.render(tank, T, cam.intrinsics_for("640x480"), sc.water, seeds[k])
        clouds.append(cam.camera_cloud_message(f, vehicle, T, f.intrinsics, stamp=k + 1, seq=0))
    pc = perceive_clouds(clouds)
    assert pc.found, pc.reason
    on_pipe = np.abs(radial_distance(pc.points.xyz(), c, d) - sc.pipe.outer_diameter / 2) < 0.06  # 2 sigma at 4 m
    assert on_pipe.mean() > 0.9, f"{100 * on_pipe.mean():.0f}% of the points on the pipe"


@pytest.mark.parametrize("cameras", [1, 2, 3, 8, 9, 40])
def test_camera_views_are_numpy_s_unique_rows(cameras: int):
    """A few cameras are found by comparison and many by sorting: the same views, order and rows either way."""
    rng = np.random.default_rng(cameras)
    views = rng.uniform(-5, 5, (cameras, 3))
    views[: cameras // 2, 0] = 1.25  # ties in the first column: the second decides the order
    o = views[rng.integers(0, cameras, 3000)] + rng.uniform(-4e-4, 4e-4, (3000, 3))  # within the rounding
    got_views, got_which = camera_views(o)
    want_views, want_which = np.unique(np.round(o, 3), axis=0, return_inverse=True)
    assert np.array_equal(got_views, want_views) and np.array_equal(got_which, want_which.reshape(-1))
