"""A simulated underwater stereo camera: raycast depth with water optics and stereo-like noise.

:func:`render` casts one ray per pixel from ``T_world_camera`` (optical frame: z forward, x right, y down)
into a :class:`agents.scene.Tank` and returns an organised :class:`Frame` in the **camera frame**:
xyz float32 (H, W, 3) with NaN where there is no point, rgb uint8 (H, W, 3), label int32 (H, W).

Water effects (parameters in :class:`agents.scene.Water`):

- depth noise along the ray, sigma = k * z**2 (stereo triangulation error grows with the square of depth);
- dropouts at grazing incidence, random matching failures, beyond the stereo range or the visibility limit;
- colour attenuated per channel with range (red first, Beer-Lambert) and hazed towards the backscatter colour;
- marine-snow particles: small bright blobs in the water in front of the scene, labelled ``Label.SNOW``.
- stereo flying pixels: at depth edges, some far-side pixels get a depth and colour mixed between the two
  surfaces, labelled ``Label.EDGE`` (neither pipe nor background: they count against precision).

Everything random draws from one ``numpy.random.Generator`` seeded by ``seed``: same seed, same frame.

This is the **fast** camera model. ``render(..., camera="stereo")`` instead renders a rectified image pair and
matches it with OpenCV's StereoSGBM (:mod:`agents.stereo`, which uses this module's ray casting, shading, water
colour and snow): stereo's real artefacts instead of a model of them, at several times the cost. The demo, the
agents' cameras and the sample recordings use the fast model: it is cheaper on a 2-core machine that renders two
vehicles' frames while running the services, and the recordings' replay regression is pinned to its frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.scene import SCENARIOS, Label, Scenario, Tank, Water, build_tank
from agents.sim_names import CAMERA_MODELS, RESOLUTIONS, CameraModel
from schemas.arrays import PackedPoints
from schemas.geometry import Pose
from schemas.messages import CameraCloud, CameraIntrinsics

INTRINSICS: dict[str, CameraIntrinsics] = {
    # About 70 degrees horizontal field of view behind a flat port, square pixels, centred principal point.
    "640x480": CameraIntrinsics(width=640, height=480, fx=460.0, fy=460.0, cx=319.5, cy=239.5),
    "1280x720": CameraIntrinsics(width=1280, height=720, fx=920.0, fy=920.0, cx=639.5, cy=359.5),
}

if tuple(INTRINSICS) != RESOLUTIONS:
    raise ImportError(f"agents.sim_names.RESOLUTIONS {RESOLUTIONS} does not name the camera's {tuple(INTRINSICS)}")

_AMBIENT, _LAMP, _DAYLIGHT = 0.30, 0.55, 0.25  # shading: ambient + headlamp + downwelling daylight


@dataclass(frozen=True)
class Frame:
    """One organised camera frame, camera optical frame, row-major."""

    xyz: np.ndarray  # (H, W, 3) float32 [m, camera frame], NaN = no point
    rgb: np.ndarray  # (H, W, 3) uint8
    label: np.ndarray  # (H, W) int32, agents.scene.Label values
    intrinsics: CameraIntrinsics
    T_world_camera: np.ndarray  # (4, 4)
    stereo_baseline: float | None = None  # [m] the rig's, when a stereo matcher made the depth

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool, pixels with a point."""
        return np.isfinite(self.xyz[..., 2])


def intrinsics_for(resolution: str) -> CameraIntrinsics:
    """The preset for '640x480' or '1280x720'."""
    try:
        return INTRINSICS[resolution]
    except KeyError:
        raise ValueError(f"unknown resolution {resolution!r}; presets are {sorted(INTRINSICS)}") from None


def _pixel_rays(intr: CameraIntrinsics) -> np.ndarray:
    """(H, W, 3) float64 ray directions in the camera frame, scaled so that z = 1."""
    u = (np.arange(intr.width) - intr.cx) / intr.fx
    v = (np.arange(intr.height) - intr.cy) / intr.fy
    d = np.ones((intr.height, intr.width, 3))
    d[..., 0] = u[None, :]
    d[..., 1] = v[:, None]
    return d


def shade(albedo: np.ndarray, n_facing: np.ndarray, d_light: np.ndarray, glow: np.ndarray) -> np.ndarray:
    """(P, 3) linear colour of surfaces of ``albedo`` (P, 3) lit by ambient light, a headlamp shining along the
    unit directions ``d_light`` (P, 3) and downwelling daylight; ``n_facing`` (P, 3) world normals turned towards
    the viewer. Pixels where ``glow`` (P,) bool (the water surface) show their albedo unshaded."""
    lamp = np.clip(-(n_facing * d_light).sum(-1), 0.0, 1.0)
    daylight = np.clip(-n_facing[:, 2], 0.0, 1.0)  # normals facing up (-z in NED) see the daylight
    shaded = albedo * (_AMBIENT + _LAMP * lamp + _DAYLIGHT * daylight)[..., None]
    shaded[glow] = albedo[glow]  # the surface glows with daylight
    return shaded


def through_water(linear: np.ndarray, r: np.ndarray, water: Water) -> np.ndarray:
    """(P, 3) float image levels [0, 255] of (P, 3) linear colours in [0, 1] seen over range r (P,) [m]:
    attenuated per channel and hazed towards the backscatter colour (the model of :class:`agents.scene.Water`)."""
    att = np.exp(-np.asarray(water.attenuation)[None, :] * r[:, None])
    haze = np.asarray(water.backscatter_rgb, dtype=float) * (1.0 - np.exp(-water.backscatter_coeff * r))[:, None]
    return 255.0 * linear * att + haze


def water_colour(linear: np.ndarray, r: np.ndarray, water: Water, rng: np.random.Generator) -> np.ndarray:
    """Attenuate (P, 3) linear colours in [0, 1] over range r (P,) and add haze and noise -> uint8."""
    c = through_water(linear, r, water) + rng.normal(0.0, water.colour_noise, size=linear.shape)
    return np.clip(np.rint(c), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class Raycast:
    """One ray per pixel of a camera cast into a tank, flat (P,) in row-major pixel order."""

    depth: np.ndarray  # (P,) float64 z of the hit in the camera frame [m], inf where no hit
    gid: np.ndarray  # (P,) int64 geometry id of the hit, 0 where no hit
    ok: np.ndarray  # (P,) bool, the ray hit something
    n_world: np.ndarray  # (P, 3) float64 world normal of the hit triangle
    d_cam: np.ndarray  # (P, 3) float64 ray direction in the camera frame, z = 1
    d_world: np.ndarray  # (P, 3) float64 the same in world
    norm: np.ndarray  # (P,) |d_cam|: range along the ray = depth * norm


def raycast(tank: Tank, T_world_camera: np.ndarray, intr: CameraIntrinsics) -> Raycast:
    """Cast one ray per pixel of ``intr`` from ``T_world_camera`` into ``tank``."""
    import open3d as o3d

    T = np.asarray(T_world_camera, dtype=float)
    d_cam = _pixel_rays(intr).reshape(-1, 3)  # (P, 3), z = 1
    d_world = d_cam @ T[:3, :3].T
    rays = np.empty((d_cam.shape[0], 6), dtype=np.float32)
    rays[:, :3] = T[:3, 3]
    rays[:, 3:] = d_world
    hit = tank.scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
    depth = hit["t_hit"].numpy().astype(float)  # = z in the camera frame, since d_cam has z = 1
    gid = hit["geometry_ids"].numpy().astype(np.int64)
    n_world = hit["primitive_normals"].numpy().astype(float)
    ok = np.isfinite(depth) & (gid != o3d.t.geometry.RaycastingScene.INVALID_ID)
    gid = np.where(ok, gid, 0)
    return Raycast(depth, gid, ok, n_world, d_cam, d_world, np.linalg.norm(d_cam, axis=1))


def render(
    tank: Tank,
    T_world_camera: np.ndarray,
    intr: CameraIntrinsics,
    water: Water,
    seed: int = 0,
    camera: CameraModel = "fast",
) -> Frame:
    """Render one frame of ``tank`` seen from ``T_world_camera`` through ``water``.

    ``camera="fast"`` (the default, the demo's) is the raycast with the parametric noise model of this module;
    ``camera="stereo"`` renders a rectified image pair and matches it (:func:`agents.stereo.render_stereo`)."""
    if camera == "stereo":
        from agents.stereo import render_stereo

        return render_stereo(tank, T_world_camera, intr, water, seed).frame
    if camera != "fast":
        raise ValueError(f"unknown camera model {camera!r}; models are {list(CAMERA_MODELS)}")
    rng = np.random.default_rng(seed)
    H, W = intr.height, intr.width
    T = np.asarray(T_world_camera, dtype=float)
    rc = raycast(tank, T, intr)
    depth, gid, n_world, ok, d_cam, norm = rc.depth, rc.gid, rc.n_world, rc.ok, rc.d_cam, rc.norm

    d_unit = rc.d_world / norm[:, None]
    rng_m = np.where(ok, depth * norm, np.inf)  # range along the ray [m]
    cos_inc = (n_world * d_unit).sum(-1)
    n_facing = n_world * -np.sign(cos_inc)[:, None]  # normal turned towards the camera
    abs_cos = np.abs(cos_inc)

    # Dropouts: grazing incidence (hard then soft), random failures, range and visibility limits.
    soft = (water.grazing_soft_cos - abs_cos) / max(water.grazing_soft_cos - water.grazing_cos, 1e-9)
    p_drop = np.clip(soft, 0.0, 1.0) + water.random_dropout
    keep = ok & (rng.random(p_drop.shape) >= p_drop) & (rng_m <= water.max_range)
    keep &= np.exp(-np.mean(water.attenuation) * rng_m) >= water.min_contrast

    label = np.where(keep, tank.labels[gid], int(Label.NONE)).astype(np.int32)
    albedo = tank.albedo[gid]
    shaded = shade(albedo, n_facing, d_unit, label == Label.SURFACE)
    z_true = np.where(keep, depth, np.inf)

    snow_z = _add_snow(z_true, label, shaded, intr, water, rng)
    z_true = np.where(np.isfinite(snow_z), snow_z, z_true)
    r_final = z_true * norm
    good = np.isfinite(z_true)
    rgb = np.zeros((d_cam.shape[0], 3), dtype=np.uint8)
    rgb[good] = water_colour(shaded[good], r_final[good], water, rng)
    _flying_pixels(z_true.reshape(H, W), rgb.reshape(H, W, 3), label.reshape(H, W), water, rng)
    z_noisy = z_true + rng.normal(0.0, 1.0, z_true.shape) * water.depth_noise_k * np.where(good, z_true, 0) ** 2
    xyz = np.where(good[:, None], d_cam * z_noisy[:, None], np.nan).astype(np.float32)
    return Frame(
        xyz=xyz.reshape(H, W, 3),
        rgb=rgb.reshape(H, W, 3),
        label=label.reshape(H, W),
        intrinsics=intr,
        T_world_camera=T,
    )


def _flying_pixels(z: np.ndarray, rgb: np.ndarray, label: np.ndarray, water: Water, rng: np.random.Generator) -> None:
    """Stereo "flying pixels" (in place on the (H, W) views): at a depth edge (neighbours differing by more
    than ``water.edge_jump`` of their depth), the far-side pixel is taken, with probability
    ``water.flying_pixels``, to a depth and a colour mixed between the two surfaces; labelled ``Label.EDGE``."""
    if water.flying_pixels <= 0:
        return
    for axis in (0, 1):
        a = z[:-1, :] if axis == 0 else z[:, :-1]
        b = z[1:, :] if axis == 0 else z[:, 1:]
        with np.errstate(invalid="ignore"):
            edge = np.isfinite(a) & np.isfinite(b) & (np.abs(a - b) > water.edge_jump * np.minimum(a, b))
        ii, jj = np.nonzero(edge)
        # index of the far and the near pixel of each edge pair
        i2, j2 = (ii + 1, jj) if axis == 0 else (ii, jj + 1)
        a_far = a[ii, jj] > b[ii, jj]
        fi, fj = np.where(a_far, ii, i2), np.where(a_far, jj, j2)
        ni, nj = np.where(a_far, i2, ii), np.where(a_far, j2, jj)
        take = (rng.random(fi.size) < water.flying_pixels) & (label[fi, fj] != Label.EDGE)
        fi, fj, ni, nj = fi[take], fj[take], ni[take], nj[take]
        u = rng.random(fi.size)  # 0: at the near surface, 1: at the far one
        z[fi, fj] = z[ni, nj] + u * (z[fi, fj] - z[ni, nj])
        mix = u[:, None] * rgb[fi, fj].astype(float) + (1 - u[:, None]) * rgb[ni, nj].astype(float)
        rgb[fi, fj] = np.clip(np.rint(mix), 0, 255).astype(np.uint8)
        label[fi, fj] = int(Label.EDGE)


@dataclass(frozen=True)
class Snow:
    """Marine-snow particles in a camera's view: pixel position, depth and projected size, far ones first."""

    z: np.ndarray  # (N,) depth in the camera frame [m]
    px: np.ndarray  # (N,) column of the centre [px]
    py: np.ndarray  # (N,) row of the centre [px]
    side: np.ndarray  # (N,) int, side of the painted square [px]


def snow_particles(intr: CameraIntrinsics, water: Water, rng: np.random.Generator) -> Snow | None:
    """Draw the particles of ``water.snow_density`` in the view frustum of ``intr`` (None when there are none).

    Particles are uniform in the frustum up to ``water.snow_max_range``; each covers a square of about its
    projected diameter (1 to 7 px)."""
    zmax = water.snow_max_range
    volume = (intr.width / intr.fx * zmax) * (intr.height / intr.fy * zmax) * zmax / 3.0
    n = int(rng.poisson(water.snow_density * volume)) if water.snow_density > 0 else 0
    if n == 0:
        return None
    z = zmax * rng.random(n) ** (1.0 / 3.0)  # uniform in volume: density of z grows as z**2
    px = rng.random(n) * intr.width
    py = rng.random(n) * intr.height
    keep = z > 0.2
    z, px, py = z[keep], px[keep], py[keep]
    side = np.clip(np.rint(2.0 * intr.fx * water.snow_radius / z), 1, 7).astype(int)
    order = np.argsort(-z)  # far first, so the nearest particle on a pixel is written last
    return Snow(z[order], px[order], py[order], side[order])


def paint_snow(z_scene: np.ndarray, snow: Snow, intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Where each particle of ``snow`` is nearer than the scene depth ``z_scene`` (P,): (P,) particle depth
    (inf elsewhere) and (P,) index into ``snow`` of the particle seen (-1 elsewhere)."""
    z_snow = np.full(z_scene.shape, np.inf)
    owner = np.full(z_scene.shape, -1, dtype=np.int64)
    z, px, py, side = snow.z, snow.px, snow.py, snow.side
    for s in np.unique(side):
        sel = side == s
        off = np.arange(s) - (s - 1) / 2.0
        u = np.rint(px[sel, None, None] + off[None, None, :]).astype(int)
        v = np.rint(py[sel, None, None] + off[None, :, None]).astype(int)
        u, v = np.broadcast_arrays(u, v)
        zz = np.broadcast_to(z[sel, None, None], u.shape)
        pid = np.broadcast_to(np.flatnonzero(sel)[:, None, None], u.shape)
        inside = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
        idx = (v * intr.width + u)[inside]
        zz, pid = zz[inside], pid[inside]
        nearer = zz < np.minimum(z_scene[idx], z_snow[idx])
        z_snow[idx[nearer]] = zz[nearer]
        owner[idx[nearer]] = pid[nearer]
    return z_snow, owner


SNOW_RGB = np.array([0.95, 0.97, 1.0])  # linear colour of a particle at full brightness


def _add_snow(
    z_scene: np.ndarray,
    label: np.ndarray,
    shaded: np.ndarray,
    intr: CameraIntrinsics,
    water: Water,
    rng: np.random.Generator,
) -> np.ndarray:
    """Paint marine-snow particles in front of the scene (modifies ``label`` and ``shaded`` in place).

    Returns (P,) particle depth where a particle is the nearest thing on a pixel, else inf."""
    snow = snow_particles(intr, water, rng)
    if snow is None:
        return np.full(z_scene.shape, np.inf)
    z_snow, _ = paint_snow(z_scene, snow, intr)
    hit = np.isfinite(z_snow)
    label[hit] = int(Label.SNOW)
    brightness = rng.uniform(0.75, 1.0, int(hit.sum()))
    shaded[hit] = SNOW_RGB[None, :] * brightness[:, None]
    return z_snow


def render_scenario(
    scenario: str | Scenario,
    resolution: str = "640x480",
    seed: int = 0,
    T_world_camera: np.ndarray | None = None,
    camera: CameraModel = "fast",
) -> Frame:
    """Build the scenario's tank and render one frame (from the scenario's camera pose unless given) with the
    ``camera`` model ("fast" or "stereo", see :func:`render`)."""
    sc = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    T = sc.T_world_camera() if T_world_camera is None else T_world_camera
    return render(build_tank(sc), T, intrinsics_for(resolution), sc.water, seed, camera)


def camera_cloud_message(
    frame: Frame,
    vehicle: str,
    T_world_camera: np.ndarray,
    intrinsics: CameraIntrinsics,
    stamp: int,
    seq: int,
) -> CameraCloud:
    """Pack ``frame`` as a CameraCloud: width*height records in row-major order, NaN kept for no point."""
    xyz = frame.xyz.reshape(-1, 3)
    rgb = frame.rgb.reshape(-1, 3)
    n = intrinsics.width * intrinsics.height
    if xyz.shape[0] != n:
        raise ValueError(f"frame has {xyz.shape[0]} pixels, intrinsics {intrinsics.width}x{intrinsics.height}")
    return CameraCloud(
        stamp=stamp,
        seq=seq,
        vehicle=vehicle,
        frame_id=f"{vehicle}/camera",
        intrinsics=intrinsics,
        T_world_camera=Pose.of_matrix(T_world_camera),
        points=PackedPoints.from_xyz_rgb(xyz, rgb),
        stereo_baseline=frame.stereo_baseline,
    )
