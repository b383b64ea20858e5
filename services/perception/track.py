"""Tracking: a stream of frames looks for the last pipe found where it was, between full detections.

Each cloud's points inside a box around the tracked pipe are taken in the camera's own frame (only those are
moved to the world), the band of the last cylinder is refitted, and the full detection runs again when the band
holds too few points, the refit strays, a vehicle joins, or ``redetect_seconds`` of stamps have passed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas.arrays import xyz_view
from schemas.geometry import Vector3
from schemas.messages import CameraCloud, PipeCloud, PipeModel, StageReport
from services.perception.config import PerceptionConfig
from services.perception.detect import StageLog, on_surface
from services.perception.edges import stereo_edges
from services.perception.points import cloud_view, in_box, pack, part_index, stereo_baselines, to_world
from services.planner.cylinder import Cylinder


@dataclass
class Selected:
    """One cloud's per-point pass: its surviving points in the world frame, or why none."""

    key: tuple[object, ...]  # see memo_key
    colour_used: bool
    xyz_world: np.ndarray  # (M, 3)
    rgb: np.ndarray  # (M, 3) uint8 (zeros without colours)
    why: str
    stages: list[StageReport]
    warnings: list[str]
    thin: np.ndarray  # (M,) bool: the points the plane and cluster stages use (see image_thinning)


@dataclass
class SelectionMemo:
    """Each vehicle's last per-point pass, so a cloud fused again with a newer one is not filtered twice.

    Keyed by the very message (its points' data object), stamp, seq, pose and the colour decision; a reused
    pass reports its stages with 0 s and says so in the note.
    """

    by_vehicle: dict[str, Selected] = field(default_factory=dict)
    near: dict[str, Near] = field(default_factory=dict)  # each vehicle's last cloud near the tracked pipe
    reused: int = 0
    track: PipeModel | None = None  # the last pipe found: the next frames look for it there first
    track_sources: tuple[str, ...] = ()  # the vehicles whose clouds it was found in
    tracked_points: dict[str, int] = field(default_factory=dict)  # how many of its points each vehicle saw
    detected_stamp: int = 0  # the newest source stamp of the last full detection [ns]
    tracked: int = 0  # frames answered by tracking


def memo_key(cloud: CameraCloud) -> tuple[object, ...]:
    return (cloud.points.data, cloud.stamp, cloud.seq, cloud.T_world_camera)


def same_cloud(a: tuple[object, ...], b: tuple[object, ...]) -> bool:
    """The same message: the very same data object (no string comparison of 6 MB), same stamp, seq and pose."""
    return len(a) == len(b) and a[0] is b[0] and a[1:] == b[1:]


def tracking_due(memo: SelectionMemo, cfg: PerceptionConfig, newest: int) -> bool:
    """A pipe to track, and not yet time for the periodic full detection: the clouds' newest stamp
    ``newest`` [ns] within ``redetect_seconds`` after the detection's (stamps, not the clock, so a replay
    decides as the mission did; a stamp older than the detection's starts a new stream)."""
    period = int(cfg.shape.redetect_seconds * 1e9)
    return memo.track is not None and period > 0 and memo.detected_stamp <= newest < memo.detected_stamp + period


def _track_box(model: PipeModel, reach: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """World box around the tracked pipe: its extent lengthened by ``reach`` at both ends (so that it can grow
    as more of it comes into view), widened by its radius, 4 bands and 0.1 m."""
    a, b = (e.to_numpy() for e in model.ends)
    d = model.axis_direction.to_numpy()
    a, b = a - reach * d, b + reach * d
    margin = 4.0 * max(model.inlier_band, 0.002) + model.radius + 0.1
    return np.minimum(a, b) - margin, np.maximum(a, b) + margin


def perceive_tracked(
    clouds: list[CameraCloud], colour_used: bool, cfg: PerceptionConfig, memo: SelectionMemo, log: StageLog
) -> PipeCloud | None:
    """The stream's fast path: each cloud's points inside the tracked pipe's box (tested in the camera's own
    frame, so only those are moved to the world), then :func:`_track`. None when tracking fails (the full
    detection runs instead). Only for vehicles that were in the detection: one that joins may see another
    stretch of the pipe, so its first cloud is detected in full."""
    assert memo.track is not None
    log.start()
    lo, hi = _track_box(memo.track)
    xyz_parts, rgb_parts, origin_parts, n_in, reused = [], [], [], 0, 0
    for cloud in clouds:
        near = memo.near.get(cloud.vehicle)
        fits = near is not None and same_cloud(near.key, memo_key(cloud)) and near.colour_used == colour_used
        if near is None or not fits or (lo < near.lo).any() or (hi > near.hi).any():
            near = _near_box(cloud, lo - _BOX_SLACK, hi + _BOX_SLACK, colour_used)
            memo.near[cloud.vehicle] = near
        else:
            reused += 1
        n_in += near.n_in
        xyz_parts.append(near.xyz)
        rgb_parts.append(near.rgb)
        origin_parts.append(np.broadcast_to(near.origin, near.xyz.shape))
    fused = np.concatenate(xyz_parts)
    note = "points near the tracked pipe, each cloud in its own frame"
    note += f" ({reused} cloud(s) as in their last frame)" if reused else ""
    log.done("track box", n_in, fused.shape[0], note)
    expected = sum(memo.tracked_points.get(c.vehicle, 0) for c in clouds)
    sel, _ = _track(fused, np.concatenate(origin_parts), cfg, memo, log, expected)
    if sel is None:
        return None
    source = part_index(xyz_parts)[sel]
    colours = np.take(np.concatenate(rgb_parts), sel, axis=0) if colour_used else None
    points, colours, source = stereo_edges(np.take(fused, sel, axis=0), colours, source, clouds, cfg, log)
    return PipeCloud(
        stamp=max(c.stamp for c in clouds),
        sources=tuple(c.vehicle for c in clouds),
        source_stamps=tuple(c.stamp for c in clouds),
        found=True,
        points=pack(points, colours, source),
        viewpoints=tuple(Vector3.of(c.T_world_camera.to_matrix()[:3, 3]) for c in clouds),
        baselines=stereo_baselines(clouds),
        stages=tuple(log.stages),
        warnings=tuple(log.warnings),
    )


_BOX_SLACK = 0.05  # [m] a cloud's box points are kept this much wider, so the next frames' boxes fit inside


@dataclass
class Near:
    """One cloud's points inside a world box around the tracked pipe (moved to the world), for reuse while
    the same message is fused again and the pipe's box stays inside ``lo``-``hi``."""

    key: tuple[object, ...]  # see memo_key
    colour_used: bool
    lo: np.ndarray  # (3,) world box the points were taken from
    hi: np.ndarray
    xyz: np.ndarray  # (M, 3) world
    rgb: np.ndarray  # (M, 3) uint8 (zeros without colours)
    origin: np.ndarray  # (3,) the camera position
    n_in: int  # points of the cloud


def _near_box(cloud: CameraCloud, lo: np.ndarray, hi: np.ndarray, colour_used: bool) -> Near:
    """The cloud's points inside the world box [lo, hi], tested in the camera's own frame (against the box's
    bounding box there, then in the world), so only those few are moved."""
    xyz_cam, records = cloud_view(cloud)
    T = cloud.T_world_camera.to_matrix()
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    c_cam = (corners - T[:3, 3]) @ T[:3, :3]  # the box's corners in the camera frame
    idx = in_box(xyz_cam, c_cam.min(axis=0), c_cam.max(axis=0))  # NaN points fail every comparison
    # whole records taken, then viewed: a row gather from the strided float32 view is several times slower
    rec = np.take(records, idx)
    view = xyz_view(rec)
    world = to_world(view if view is not None else np.take(xyz_cam, idx, axis=0), T)
    inside = in_box(world, lo, hi)
    rec, world = np.take(rec, inside), np.take(world, inside, axis=0)
    if colour_used:
        rgb = np.column_stack([rec["red"], rec["green"], rec["blue"]]).astype(np.uint8)
    else:
        rgb = np.zeros((rec.size, 3), np.uint8)
    return Near(memo_key(cloud), colour_used, lo, hi, world, rgb, T[:3, 3].copy(), xyz_cam.shape[0])


def _track(
    xyz: np.ndarray, origins: np.ndarray, cfg: PerceptionConfig, memo: SelectionMemo, log: StageLog, expected: int
) -> tuple[np.ndarray | None, str]:
    """The pipe where it was last found: the points in the band of the last cylinder (within its extent and
    a margin), refitted; (indices, '') when that still holds, (None, '') to run the full detection -- when
    the band holds under ``track_share`` of ``expected`` (what the detection found in these vehicles'
    clouds) or the refit strays (axis > 5 deg, radius out of the prior)."""
    model = memo.track
    sc = cfg.shape
    if model is None:
        return None, ""
    log.start()
    floor = 0.002
    box_lo, box_hi = _track_box(model)
    cand = in_box(xyz, box_lo, box_hi)
    on = on_surface(model, np.take(xyz, cand, axis=0), np.take(origins, cand, axis=0), floor)
    sel = cand[on]
    if sel.size < sc.track_share * expected or sel.size < 30:
        log.done("track", cand.size, sel.size, f"lost: {sel.size} points in the band, detected {expected}")
        memo.track = None
        return None, ""
    pick = sel if sel.size <= 1500 else np.random.default_rng(cfg.seed).choice(sel, 1500, replace=False)
    refit = _refine_track(model, np.take(xyz, pick, axis=0), np.take(origins, pick, axis=0))
    d0, d1 = model.axis_direction.to_numpy(), refit.axis_direction.to_numpy()
    r0, r1 = cfg.prior.radius
    tol = sc.radius_tolerance
    if abs(float(d0 @ d1)) < np.cos(np.radians(5.0)) or not r0 * (1 - tol) <= refit.radius <= r1 * (1 + tol):
        log.done("track", cand.size, 0, f"lost: the refit turned or left the prior (r {1000 * refit.radius:.1f} mm)")
        memo.track = None
        return None, ""
    # keep the full extent found by detection (a refit on part of the view may see less of it); the band is
    # drawn again only if the refit moved the surface by more than a quarter of it anywhere in the box (the
    # band is 3 sigma wide each side: a shift under 0.75 sigma moves only points in the tails across its edge)
    if _surface_shift(model, refit, box_hi - box_lo) > 0.25 * max(model.inlier_band, floor):
        on = on_surface(refit, np.take(xyz, cand, axis=0), np.take(origins, cand, axis=0), floor)
        sel = cand[on]
    refit = _grown(refit, np.take(xyz, sel, axis=0))
    length = float(np.linalg.norm(refit.ends[1].to_numpy() - refit.ends[0].to_numpy()))
    if length > 1.2 * cfg.prior.length[1]:
        log.done("track", cand.size, 0, f"lost: the band grew to {length:.2f} m, beyond the length prior")
        memo.track = None
        return None, ""
    memo.tracked += 1
    memo.track = refit
    log.model = refit
    log.done("track", cand.size, sel.size, (
        f"tracked the last pipe: r {1000 * refit.radius:.1f} mm, {sel.size} points in its band "
        f"(full detection every {sc.redetect_seconds:g} s of stamps)"
    ))  # fmt: skip
    return sel, ""


def _grown(model: PipeModel, p: np.ndarray) -> PipeModel:
    """The model's extent widened to the axial span (0.5th to 99.5th percentile) of its band's points ``p``
    (N, 3) where they reach past its ends: a pipe coming into view is followed, 0.3 m per frame at most (the
    track box), and never shrinks between detections (a subset of the views may see less of it)."""
    c, d = model.axis_point.to_numpy(), model.axis_direction.to_numpy()
    t_ends = [float((e.to_numpy() - c) @ d) for e in model.ends]
    lo, hi = min(t_ends), max(t_ends)
    if p.shape[0] >= 30:
        a, b = np.percentile((p - c) @ d, [0.5, 99.5])
        lo, hi = min(lo, float(a)), max(hi, float(b))
    return model.model_copy(update={"ends": (Vector3.of(c + lo * d), Vector3.of(c + hi * d))})


def _surface_shift(a: PipeModel, b: PipeModel, size: np.ndarray) -> float:
    """A bound [m] on how far the surface of ``b`` lies from that of ``a`` within a box of diagonal ``size``
    around them: radius change, plus the axis' shift, plus its turn times the box's diagonal."""
    da, db = a.axis_direction.to_numpy(), b.axis_direction.to_numpy()
    turn = float(np.linalg.norm(np.cross(da, db)))
    w = b.axis_point.to_numpy() - a.axis_point.to_numpy()
    shift = float(np.linalg.norm(w - (w @ da) * da))
    return abs(b.radius - a.radius) + shift + turn * float(np.linalg.norm(size))


def _refine_track(model: PipeModel, p: np.ndarray, o: np.ndarray) -> PipeModel:
    """The tracked model moved to (N, 3) points ``p`` seen from origins ``o``: a few Gauss-Newton steps along
    the rays from where it was (or geometric ones without a ray fit), extent and noise kept."""
    from services.planner.cylinder import refine_cylinder
    from services.planner.noise import NoiseModel, refine_along_rays

    cyl = Cylinder(model.axis_point.to_numpy(), model.axis_direction.to_numpy(), model.radius)
    if model.ray_fit and model.noise_range > 0:
        noise = NoiseModel(model.noise_sigma, model.noise_range, "the tracked model")
        new, _ = refine_along_rays(p, o, cyl, noise, iterations=4)
    else:
        new = refine_cylinder(p, cyl, 4, huber=0.5 * max(model.inlier_band, 1e-3))
    d = new.d if float(new.d @ cyl.d) >= 0 else -new.d
    shift = float((model.axis_point.to_numpy() - new.c) @ d)
    return model.model_copy(
        update={"axis_point": Vector3.of(new.c + shift * d), "axis_direction": Vector3.of(d), "radius": new.r}
    )
