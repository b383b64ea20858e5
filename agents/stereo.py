"""The simulator's stereo camera: a rectified image pair of the tank, matched by OpenCV's semi-global block matching.

:func:`render_stereo` renders the left and right images of a parallel rig (the right camera ``baseline`` metres
along the left camera's +x) with textured surfaces (:mod:`agents.texture`), the same shading, attenuation,
backscatter and marine snow as :mod:`agents.camera` (its functions, not a copy), a small optical blur and
per-image sensor noise; then ``cv2.StereoSGBM`` (uniqueness, left-right check, speckle filter) gives a disparity
``d`` per left pixel and the depth ``z = fx * baseline / d``. The result is the same organised
:class:`agents.camera.Frame` as the fast camera's (with ``stereo_baseline`` set, as a real stereo driver says it
in its CameraCloud), in the **left** camera's optical frame: xyz NaN where there is
no disparity, rgb from the left image, labels from the left raycast. The cloud so carries stereo's own
artefacts rather than a model of them: holes on hazy or featureless surfaces (the water surface's bright
underside, far walls in turbid water), in the left band the disparity search cannot reach and in the occluded
band beside a foreground object; foreground fattened over the background at depth edges and thin parts lost;
disparity quantised to 1/16 px with SGBM's sub-pixel bias (depth steps growing as ``z**2``); wrong matches and
speckle that the speckle filter leaves (marine snow's disparity dragged over the background). The small white
box, though plain, is mostly filled in from its edges by SGBM's smoothness terms.

Labels: a valid pixel takes the label its left ray hit (``Label.SNOW`` where a particle is in front). Near a
depth edge of the ground truth (within the matching window), a pixel whose stereo depth is off the surface its
ray hit by more than ``water.edge_jump`` of the depth is labelled ``Label.EDGE``, as the fast camera labels its
flying pixels: a point at the wrong surface's depth is neither pipe nor background.

Rig defaults: a 0.12 m baseline, the figure of common compact stereo heads (the Point Grey Bumblebee2 and the
Stereolabs ZED both have 120 mm), behind the fast camera's intrinsics (``agents.camera.INTRINSICS``: fx 460 px at
640x480, about 70 degrees wide); the focal length is the intrinsics' ``fx``. At 640x480 that gives
``fx * baseline`` = 55.2 px m: 25 px of disparity at the pipe's 2.2 m, 14 px at 4 m, one pixel of disparity
error worth 9 cm of depth at 2.2 m. The disparity search covers ranges from ``min_range`` (0.75 m: 80 disparities,
depths from 0.70 m) outwards, which holds a vehicle's camera hovering off its station nearer than planned (with
0.9 m, 64 disparities, campaign cameras 0.7-0.9 m from the pipe lost it); a match at the search's last disparity is
saturated (the true one lies beyond) and has no depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from agents.camera import SNOW_RGB, Frame, Raycast, Snow, paint_snow, raycast, shade, snow_particles, through_water
from agents.scene import Label, Tank, Water
from agents.texture import textured_albedo
from schemas.messages import CameraIntrinsics


@dataclass(frozen=True)
class StereoRig:
    """Geometry of the stereo head and the settings of its matcher (OpenCV StereoSGBM)."""

    baseline: float = 0.12  # distance between the optical centres, right camera along +x of the left [m]
    min_range: float = 0.75  # nearest depth the disparity search reaches [m]; sets numDisparities
    block_size: int = 5  # matching window side [px], odd
    uniqueness_ratio: int = 10  # [%] margin by which the best match must beat the second best
    speckle_window: int = 100  # disparity blobs smaller than this [px] are removed ...
    speckle_range: int = 2  # ... when their disparities vary by at most this [px]
    disp12_max_diff: int = 1  # left-right consistency check tolerance [px]
    psf_sigma: float = 0.7  # optical blur of both images, Gaussian sigma [px]
    max_range: float | None = None  # depths beyond this are dropped [m]; None: the water's max_range

    def num_disparities(self, fx: float) -> int:
        """The disparity search range [px], a multiple of 16 covering ``min_range``."""
        return 16 * max(1, math.ceil(fx * self.baseline / self.min_range / 16.0))


@dataclass(frozen=True)
class StereoFrame:
    """A matched stereo pair: the cloud as a Frame, and what it was made from (for tests and benchmarks)."""

    frame: Frame  # the product's frame, left camera optical frame
    left: np.ndarray  # (H, W, 3) uint8 rendered left image
    right: np.ndarray  # (H, W, 3) uint8 rendered right image
    disparity: np.ndarray  # (H, W) float32 [px], NaN where the matcher gave none
    z_true: np.ndarray  # (H, W) float64 depth of what each left ray hit (snow included) [m], inf if nothing
    label_true: np.ndarray  # (H, W) int32 label of what each left ray hit (snow included), for every pixel
    rig: StereoRig


def _albedo(tank: Tank, rc: Raycast, p_world: np.ndarray) -> np.ndarray:
    """(P, 3) textured albedo of each hit (zeros where the ray hit nothing)."""
    out = np.zeros((rc.gid.size, 3))
    hits = np.flatnonzero(rc.ok)
    order = hits[np.argsort(rc.gid[hits], kind="stable")]  # pixels grouped by geometry
    gids, starts = np.unique(rc.gid[order], return_index=True)
    for g, sel in zip(gids, np.split(order, starts[1:]), strict=True):
        if tank.textures:
            p = p_world[sel].astype(np.float32)
            out[sel] = textured_albedo(tank.albedo[g], tank.textures[g], p, rc.n_world[sel], seed=int(g))
        else:
            out[sel] = tank.albedo[g]
    return out


def _view(
    tank: Tank,
    T: np.ndarray,
    intr: CameraIntrinsics,
    water: Water,
    lamp: np.ndarray,
    snow: Snow | None,
    snow_brightness: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, Raycast]:
    """One camera of the rig: its noise-free (P, 3) float image [levels], (P,) labels and depth (snow in front)."""
    rc = raycast(tank, T, intr)
    depth = np.where(rc.ok, rc.depth, np.inf)
    p_world = T[:3, 3] + rc.d_world * np.where(rc.ok, rc.depth, 0.0)[:, None]
    d_unit = rc.d_world / rc.norm[:, None]
    n_facing = rc.n_world * -np.sign((rc.n_world * d_unit).sum(-1))[:, None]  # turned towards this camera
    to_point = p_world - lamp
    d_light = to_point / np.maximum(np.linalg.norm(to_point, axis=1), 1e-9)[:, None]
    label = np.where(rc.ok, tank.labels[rc.gid], int(Label.NONE)).astype(np.int32)
    shaded = shade(_albedo(tank, rc, p_world), n_facing, d_light, label == Label.SURFACE)
    shaded[~rc.ok] = 0.0
    if snow is not None:
        z_snow, owner = paint_snow(depth, snow, intr)
        hit = np.isfinite(z_snow)
        label[hit] = int(Label.SNOW)
        shaded[hit] = SNOW_RGB[None, :] * snow_brightness[owner[hit], None]
        depth = np.where(hit, z_snow, depth)
    r = np.where(np.isfinite(depth), depth * rc.norm, 1e3)  # nothing hit: the water at "infinity"
    return through_water(shaded, r, water), label, depth, rc


def _sensor(img: np.ndarray, sigma_blur: float, noise: float, rng: np.random.Generator) -> np.ndarray:
    """Optical blur then sensor noise on an (H, W, 3) float image [levels] -> uint8."""
    import cv2

    f: np.ndarray = img.astype(np.float32)
    if sigma_blur > 0:
        f = cv2.GaussianBlur(f, (0, 0), sigma_blur)
    noisy = f + rng.normal(0.0, noise, size=f.shape)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def match(left: np.ndarray, right: np.ndarray, rig: StereoRig, fx: float) -> np.ndarray:
    """(H, W) float32 disparity [px] of the left image by StereoSGBM on the grey images, NaN where none."""
    import cv2

    bs = rig.block_size
    n = rig.num_disparities(fx)
    sgbm = cv2.StereoSGBM.create(
        minDisparity=0,
        numDisparities=n,
        blockSize=bs,
        P1=8 * bs * bs,  # the smoothness penalties OpenCV's own stereo sample uses for one channel
        P2=32 * bs * bs,
        disp12MaxDiff=rig.disp12_max_diff,
        preFilterCap=63,
        uniquenessRatio=rig.uniqueness_ratio,
        speckleWindowSize=rig.speckle_window,
        speckleRange=rig.speckle_range,
        mode=cv2.StereoSGBM_MODE_SGBM,
    )
    grey_l = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    grey_r = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    raw = sgbm.compute(grey_l, grey_r)  # int16, 16 x disparity; minDisparity - 1 (x16) where none
    disp = raw.astype(np.float32) / 16.0
    # a best match on the search's last disparity is saturated (nearer than min_range, its true disparity
    # beyond the search): SGBM cannot interpolate it and gives that whole region one depth, a plane
    disp[(raw <= 0) | (raw >= 16 * (n - 1))] = np.nan
    return disp


def _edge_zone(z: np.ndarray, jump: float, radius: int) -> np.ndarray:
    """(H, W) bool: pixels within ``radius`` of a depth edge of ``z`` (neighbours differing by > jump * depth)."""
    import cv2

    edge = np.zeros(z.shape, dtype=np.uint8)
    with np.errstate(invalid="ignore"):
        dy = np.abs(z[1:, :] - z[:-1, :]) > jump * np.minimum(z[1:, :], z[:-1, :])
        dx = np.abs(z[:, 1:] - z[:, :-1]) > jump * np.minimum(z[:, 1:], z[:, :-1])
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge |= (~np.isfinite(z)).astype(np.uint8)
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), dtype=np.uint8)
    return cv2.dilate(edge, kernel).astype(bool)


def render_stereo(
    tank: Tank,
    T_world_camera: np.ndarray,
    intr: CameraIntrinsics,
    water: Water,
    seed: int = 0,
    rig: StereoRig | None = None,
) -> StereoFrame:
    """Render the pair of the rig whose left camera is at ``T_world_camera`` and match it into a Frame."""
    rig = rig or StereoRig()
    rng = np.random.default_rng(seed)
    H, W = intr.height, intr.width
    T_left = np.asarray(T_world_camera, dtype=float)
    T_right = T_left.copy()
    T_right[:3, 3] = T_left[:3, 3] + rig.baseline * T_left[:3, 0]
    lamp = (T_left[:3, 3] + T_right[:3, 3]) / 2.0  # one headlamp between the cameras
    fb = intr.fx * rig.baseline

    snow = snow_particles(intr, water, rng)  # drawn in the left view; the right sees them fx*B/z px to the left
    brightness = rng.uniform(0.75, 1.0, snow.z.size) if snow is not None else np.zeros(0)
    snow_right = None if snow is None else replace(snow, px=snow.px - fb / snow.z)
    img_l, label_true, z_true, rc = _view(tank, T_left, intr, water, lamp, snow, brightness)
    img_r, _, _, _ = _view(tank, T_right, intr, water, lamp, snow_right, brightness)
    left = _sensor(img_l.reshape(H, W, 3), rig.psf_sigma, water.colour_noise, rng)
    right = _sensor(img_r.reshape(H, W, 3), rig.psf_sigma, water.colour_noise, rng)

    disp = match(left, right, rig, intr.fx)
    max_range = water.max_range if rig.max_range is None else rig.max_range
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (fb / disp).astype(np.float64)
    z[~(z <= max_range)] = np.nan  # NaN stays NaN
    valid = np.isfinite(z)

    z_true_img, label_img = z_true.reshape(H, W), label_true.reshape(H, W)
    label = np.where(valid, label_img, int(Label.NONE)).astype(np.int32)
    zone = _edge_zone(z_true_img, water.edge_jump, rig.block_size // 2 + 1)
    with np.errstate(invalid="ignore"):
        off = np.abs(z - z_true_img) > water.edge_jump * z_true_img
    label[valid & ((zone & off) | (label_img == Label.NONE))] = int(Label.EDGE)

    xyz = np.where(valid[..., None], rc.d_cam.reshape(H, W, 3) * z[..., None], np.nan).astype(np.float32)
    rgb = np.where(valid[..., None], left, 0).astype(np.uint8)
    frame = Frame(xyz=xyz, rgb=rgb, label=label, intrinsics=intr, T_world_camera=T_left, stereo_baseline=rig.baseline)
    return StereoFrame(frame, left, right, disp, z_true_img, label_img, rig)
