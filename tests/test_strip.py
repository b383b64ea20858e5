"""A strip the depth calls a plane: its curvature across the lines of sight on the data's own noise scale, and
its outline against the priors (services/planner/strip.py, the outline rule of services/planner/fit.py)."""

from __future__ import annotations

import numpy as np
import pytest
from stereo_frames import plan_clean_stereo_frame

from services.planner import PlannerConfig
from services.planner.strip import strip_evidence

R = 0.0375


def _strip(n: int, relief: float, sigma: float, correlated: float = 0.0, width: float = R, seed: int = 0):
    """(points, origins) of a 2 m long strip along x, 2 m in front of a camera at the origin looking along +z,
    pixels evenly across its ``width`` (half), depth profile ``relief`` x a cylinder's of that radius (1: a
    pipe, 0: a plane strip), white range noise ``sigma`` and a range error smooth across the strip and
    different from one 10 cm stretch to the next (a matcher's window-wide errors): each stretch's profile bent
    by ``correlated`` x N(0, 1) at the edges."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, n)
    y = rng.uniform(-width, width, n)
    z = 2.0 - relief * np.sqrt(np.maximum(width * width - y * y, 0.0))
    p = np.column_stack([x, y, z])
    u = p / np.linalg.norm(p, axis=1)[:, None]
    bend = rng.normal(0.0, correlated, 20)[np.floor((x + 1.0) / 0.1).astype(int).clip(0, 19)] * (y / width) ** 2
    return p + u * (rng.normal(0.0, sigma, n) + bend)[:, None], np.zeros((n, 3))


def test_a_pipe_curves_by_what_its_silhouette_predicts():
    p, o = _strip(3000, 1.0, 0.002)
    ev = strip_evidence(p, o)
    assert ev is not None and ev.profile == "curved", ev.text()
    assert abs(ev.curvature - ev.expected) < 0.15 * ev.expected and abs(ev.radius - R) < 0.002, ev.text()


def test_a_plane_strip_is_flat_when_the_noise_can_show_a_curvature():
    p, o = _strip(3000, 0.0, 0.004)
    ev = strip_evidence(p, o)
    assert ev is not None and ev.profile == "flat", ev.text()


def test_window_wide_errors_as_large_as_the_relief_leave_it_unresolved():
    """Per point the noise is 2 mm, but each 10 cm stretch is bent by about 10 cm (a matcher's window-wide errors):
    the cells cannot show a 37.5 mm relief, and the verdict says so instead of calling the strip flat."""
    p, o = _strip(3000, 0.0, 0.002, correlated=0.1)
    ev = strip_evidence(p, o)
    assert ev is not None and ev.profile == "unresolved", ev.text()


def test_the_outline_decides_only_where_the_depth_cannot_and_the_priors_agree():
    """Unresolved depth: a strip as wide as the expected pipe is one (the cylinder of its silhouette, fitted
    along the rays); a wider one (a 12 cm strip of table) is not, with its numbers; nor is a strip of the
    pipe's width whose flatness the depth shows."""
    from services.planner.fit import _pipe_by_outline
    from services.planner.noise import NoiseModel

    cfg, noise = PlannerConfig(), NoiseModel(0.004, 2.0, "test")
    p, o = _strip(3000, 0.0, 0.002, correlated=0.1)
    cyl, why = _pipe_by_outline(p, o, noise, cfg, None)
    assert cyl is not None and abs(cyl.r - R) < 0.003 and "unresolved" in why, why
    assert abs(abs(cyl.d[0]) - 1.0) < 1e-3 and abs(cyl.c[2] - 2.0) < 0.05  # behind the strip, along it
    wide, o = _strip(3000, 0.0, 0.002, correlated=0.1, width=0.06)
    cyl, why = _pipe_by_outline(wide, o, noise, cfg, None)
    assert cyl is None and "outside the expected 22-50 mm" in why, why
    flat, o = _strip(3000, 0.0, 0.004)
    cyl, why = _pipe_by_outline(flat, o, noise, cfg, None)
    assert cyl is None and "flat strip" in why, why
    short, o = _strip(3000, 0.0, 0.002, correlated=0.1)
    keep = np.abs(short[:, 0]) < 0.12
    cyl, why = _pipe_by_outline(short[keep], o[keep], noise, cfg, None)
    assert cyl is None, why


@pytest.mark.xfail(strict=True, reason="known defect: at 2 m this frame's pipe sits on the 3-sigma line of the outline "
                   "rule's curvature test (+4.9 +- 1.7 /m), and with the 80-disparity search it falls just under it")
def test_a_stereo_frame_at_two_metres_plans_by_its_outline():
    """The simulator's stereo camera (SGBM) at 2 m, end to end (render -> perception -> plan): the matcher pulls
    the pipe's half-pixel relief towards whole pixels, so that its depth alone is a plane strip (before the
    outline rule perception refused every cluster: 'none is the pipe'); its ranges still curve away from the
    camera beyond the cells' noise only just (+4.9 +- 1.7 /m, where its silhouette predicts 17 /m: close to the
    3-sigma line). It passed with the 64-disparity search, whose matches judged its first piece a cylinder by
    depth alone (r 42.2 mm, 4.7 mm wide); with 80 disparities (the rig reaching 0.70 m, which a campaign's near
    vehicles need) both pieces are flat strips by 2.9 and 0.9 sigma and perception finds no pipe."""
    sc, res = plan_clean_stereo_frame(2.0)
    assert res.candidates, res.note
    p = res.pipe
    assert abs(p.radius - sc.pipe.outer_diameter / 2) < 0.005, 1000 * p.radius
    d = np.asarray(sc.pipe.axis) / np.linalg.norm(sc.pipe.axis)
    assert abs(float(p.axis_direction.to_numpy() @ d)) > np.cos(np.radians(0.5))
