"""Cylinder fit against ground truth on simulated half-visible pipes, the PCA baseline's bias, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas.messages import PipeModel, ShapeKind
from services.planner import ConfigError, PlannerConfig, PointArrayError, fit_pipe
from services.testing.scans import SyntheticPipe, half_visible_pipe, plane_patch, visible_box, visible_sphere

CONFIG = PlannerConfig()


def errors(pipe: PipeModel, truth: SyntheticPipe) -> dict[str, float]:
    """Axis angle [deg], axis offset [m] (perpendicular distance of the fitted axis point from the true axis),
    radius error [m], worst end error [m], and the signed offset of the axis point towards the camera [m]."""
    d = pipe.axis_direction.to_numpy()
    c = pipe.axis_point.to_numpy()
    w = c - truth.axis_point
    offset = w - (w @ truth.axis_direction) * truth.axis_direction
    ends = np.array([e.to_numpy() for e in pipe.ends])
    if (ends[1] - ends[0]) @ truth.axis_direction < 0:
        ends = ends[::-1]
    to_cam = truth.camera - truth.axis_point
    to_cam -= (to_cam @ truth.axis_direction) * truth.axis_direction
    return {
        "angle_deg": float(np.degrees(np.arccos(min(1.0, abs(float(d @ truth.axis_direction)))))),
        "offset": float(np.linalg.norm(offset)),
        "radius": abs(pipe.radius - truth.radius),
        "ends": float(np.linalg.norm(ends - truth.ends, axis=1).max()),
        "towards_camera": float(offset @ to_cam / np.linalg.norm(to_cam)),
    }


CASES = [(r, length, seed) for r in (0.03, 0.045, 0.06) for length in (1.0, 2.0, 3.0) for seed in (0, 1)]


@pytest.mark.parametrize(("radius", "length", "seed"), CASES)
def test_fit_meets_accuracy_targets(radius: float, length: float, seed: int) -> None:
    # Half visible, depth noise sigma 3 mm, 5% outliers (the brief's targets).
    truth = half_visible_pipe(radius, length, n_points=20000, noise_sigma=0.003, outlier_share=0.05, seed=seed)
    pipe = fit_pipe(truth.points, CONFIG)
    err = errors(pipe, truth)
    assert pipe.shape == ShapeKind.CYLINDER, pipe.note
    assert err["angle_deg"] <= 0.5
    assert err["offset"] <= 0.003
    assert err["radius"] <= 0.002
    assert err["ends"] <= 0.02
    assert pipe.inlier_ratio > 0.85  # 5% outliers, a few more in the noise tail
    assert 0.0015 < pipe.residual < 0.004  # about the 3 mm depth noise
    assert np.radians(120) <= pipe.visible_arc <= np.radians(220)  # about half the circumference


@pytest.mark.parametrize("radius", [0.03, 0.045, 0.06])
def test_pca_baseline_axis_is_biased_towards_the_camera(radius: float) -> None:
    """vehicle_facts.md: the centroid of a half-visible cylinder sits 0.64-0.79 R off the axis, camera side."""
    truth = half_visible_pipe(radius, 2.0, n_points=20000, noise_sigma=0.003, outlier_share=0.0, seed=3)
    pca = errors(fit_pipe(truth.points, CONFIG, method="pca"), truth)
    fit = errors(fit_pipe(truth.points, CONFIG, method="fit"), truth)
    assert 0.60 * radius <= pca["towards_camera"] <= 0.82 * radius
    assert pca["offset"] == pytest.approx(pca["towards_camera"], abs=0.1 * radius)  # it is all camera-ward
    assert pca["angle_deg"] < 0.5  # "PCA gives a good axis direction"
    assert fit["offset"] < 0.1 * pca["offset"]


def test_pca_method_is_labelled_and_underestimates_radius() -> None:
    truth = half_visible_pipe(0.04, 1.5, seed=4)
    pca = fit_pipe(truth.points, CONFIG, method="pca")
    assert pca.method == "pca" and pca.shape == ShapeKind.CYLINDER
    assert pca.radius < 0.8 * truth.radius  # mean distance from an axis inside the visible half


@settings(max_examples=12, deadline=None, derandomize=True)
@given(
    radius=st.floats(0.02, 0.08),
    length=st.floats(0.8, 2.5),
    seed=st.integers(0, 10_000),
)
def test_fit_recovers_the_cylinder_it_was_given(radius: float, length: float, seed: int) -> None:
    truth = half_visible_pipe(radius, length, n_points=5000, noise_sigma=0.002, outlier_share=0.03, seed=seed)
    pipe = fit_pipe(truth.points, CONFIG)
    err = errors(pipe, truth)
    assert pipe.shape == ShapeKind.CYLINDER, pipe.note
    assert err["angle_deg"] < 0.5 and err["offset"] < 0.003 and err["radius"] < 0.002 and err["ends"] < 0.03


def test_fit_is_deterministic_and_frame_conventions_hold() -> None:
    truth = half_visible_pipe(0.04, 2.0, seed=7)
    a, b = fit_pipe(truth.points, CONFIG), fit_pipe(truth.points.copy(), CONFIG)
    assert a == b
    d = a.axis_direction.to_numpy()
    assert np.linalg.norm(d) == pytest.approx(1.0)
    e0, e1 = (e.to_numpy() for e in a.ends)
    assert np.allclose((e1 - e0) / np.linalg.norm(e1 - e0), d, atol=1e-9)
    assert a.length == pytest.approx(np.linalg.norm(e1 - e0))
    assert np.allclose(a.axis_point.to_numpy(), 0.5 * (e0 + e1))
    assert np.allclose(a.center_of_mass.to_numpy(), 0.5 * (e0 + e1))  # uniform pipe by default
    assert d @ np.array(CONFIG.axis_reference) > 0.1 or abs(d[0]) <= 0.1


def test_centre_of_mass_fraction_is_configurable() -> None:
    truth = half_visible_pipe(0.04, 2.0, seed=8)
    pipe = fit_pipe(truth.points, PlannerConfig(com_fraction=0.25))
    e0, e1 = (e.to_numpy() for e in pipe.ends)
    assert np.allclose(pipe.center_of_mass.to_numpy(), e0 + 0.25 * (e1 - e0))


# ----------------------------------------------------------------------------------------------- bad input


def test_empty_cloud_is_reported_not_raised() -> None:
    pipe = fit_pipe(np.zeros((0, 3)), CONFIG)
    assert pipe.shape == ShapeKind.UNKNOWN and "empty cloud" in pipe.note
    assert fit_pipe([], CONFIG).shape == ShapeKind.UNKNOWN


def test_too_few_points_says_how_many() -> None:
    pts = half_visible_pipe(0.04, 1.0, n_points=2000, seed=1).points[:20]
    pipe = fit_pipe(pts, CONFIG)
    assert pipe.shape == ShapeKind.UNKNOWN
    assert "too few points: 20 valid" in pipe.note and "50" in pipe.note


def test_nan_rows_are_dropped_and_counted() -> None:
    truth = half_visible_pipe(0.04, 1.5, n_points=6000, seed=2)
    pts = truth.points.copy()
    pts[::7, 1] = np.nan
    pts[::11, 2] = np.inf
    pipe = fit_pipe(pts, CONFIG)
    assert pipe.shape == ShapeKind.CYLINDER
    assert pipe.point_count == int(np.isfinite(pts).all(axis=1).sum())
    assert errors(pipe, truth)["offset"] < 0.003
    all_nan = fit_pipe(np.full((100, 3), np.nan), CONFIG)
    assert all_nan.shape == ShapeKind.UNKNOWN and "100 NaN/inf rows dropped" in all_nan.note


def test_collinear_and_coincident_points() -> None:
    t = np.linspace(0, 1, 500)[:, None]
    line = np.array([0.1, 0.2, 0.3]) + t * np.array([1.0, 2.0, -0.5])
    pipe = fit_pipe(line, CONFIG)
    assert pipe.shape == ShapeKind.UNKNOWN and "collinear" in pipe.note
    same = fit_pipe(np.ones((300, 3)), CONFIG)
    assert same.shape == ShapeKind.UNKNOWN and "coincide" in same.note


@pytest.mark.parametrize(
    ("points", "kind"),
    [
        (plane_patch(0.5, 0.4, seed=1), ShapeKind.PLANE),
        (plane_patch(0.2, 0.1, n_points=2000, seed=3), ShapeKind.PLANE),
        (visible_sphere(0.1, seed=1), ShapeKind.SPHERE),
        (visible_sphere(0.04, seed=2), ShapeKind.SPHERE),
        (visible_box((0.3, 0.2, 0.15), seed=1), ShapeKind.BOX),
        (visible_box((0.08, 0.08, 0.6), seed=4), ShapeKind.BOX),  # a square bar, pipe-like in outline
    ],
)
def test_non_cylinders_are_named_with_numbers(points: np.ndarray, kind: ShapeKind) -> None:
    pipe = fit_pipe(points, CONFIG)
    assert pipe.shape == kind, pipe.note
    assert "cylinder:" in pipe.note and "RMS" in pipe.note and "%" in pipe.note


@pytest.mark.parametrize("radius", [0.02, 0.03, 0.06])
def test_short_small_pipes_are_still_cylinders(radius: float) -> None:
    truth = half_visible_pipe(radius, 0.5, n_points=3000, seed=5)
    assert fit_pipe(truth.points, CONFIG).shape == ShapeKind.CYLINDER


@pytest.mark.parametrize("bad", [np.zeros((10, 2)), np.zeros((4, 3, 3)), np.array([["a", "b", "c"]] * 60)])
def test_malformed_arrays_raise(bad: np.ndarray) -> None:
    with pytest.raises(PointArrayError):
        fit_pipe(bad, CONFIG)


def test_bad_method_raises() -> None:
    with pytest.raises(PointArrayError, match="method"):
        fit_pipe(np.zeros((100, 3)), CONFIG, method="ransac")  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------------- config


def test_config_loads_from_toml_and_json(tmp_path) -> None:
    toml = tmp_path / "planner.toml"
    toml.write_text("[planner]\naxial_spacing = 0.1\nangle_step_deg = 30.0\n")
    assert PlannerConfig.load(toml).axial_spacing == 0.1
    js = tmp_path / "planner.json"
    js.write_text(json.dumps({"standoff": 0.2}))
    assert PlannerConfig.load(js).standoff == 0.2
    bad = tmp_path / "bad.toml"
    bad.write_text("axial_spacing = -1\n")
    with pytest.raises(ConfigError, match="axial_spacing"):
        PlannerConfig.load(bad)
    unknown = tmp_path / "unknown.json"
    unknown.write_text('{"no_such_key": 1}')
    with pytest.raises(ConfigError, match="no_such_key"):
        PlannerConfig.load(unknown)
    with pytest.raises(ConfigError, match="cannot read"):
        PlannerConfig.load(tmp_path / "missing.toml")


# ------------------------------------------------------------------ rendered frames: noise along the camera rays


def _rendered_pipe(name: str, seed: int, label: int, T_world_camera: np.ndarray | None = None):
    from agents.camera import render_scenario

    f = render_scenario(name, seed=seed, T_world_camera=T_world_camera)
    T = f.T_world_camera
    xyz = f.xyz.reshape(-1, 3)[f.label.reshape(-1) == label]
    return xyz @ T[:3, :3].T + T[:3, 3], T[:3, 3]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["clean", "turbid"])
def test_the_fit_along_the_rays_recovers_the_radius_of_a_rendered_pipe(name: str):
    """Depth noise along the rays (sigma ~1 cm at 2.2 m) pulls a geometric fit 4-9 mm short; along the rays
    the radius comes back within 2 mm, on the simulator's own frames (the ground-truth pipe pixels)."""
    from agents.scene import SCENARIOS, Label

    true_r = SCENARIOS[name].pipe.outer_diameter / 2
    for seed in (0, 1):
        pts, cam = _rendered_pipe(name, seed, int(Label.PIPE))
        ray = fit_pipe(pts, PlannerConfig(), origins=cam)
        geo = fit_pipe(pts, PlannerConfig())
        assert ray.shape == ShapeKind.CYLINDER and ray.ray_fit and ray.noise_range > 0
        assert abs(ray.radius - true_r) <= 0.002, f"{name} seed {seed}: {1000 * ray.radius:.1f} mm"
        assert geo.radius < true_r - 0.003  # the bias the ray fit removes


@pytest.mark.parametrize("pose", [((3.0, 0.2, 3.0), 25, 35), ((3.3, 0.9, 3.2), 0, 40)], ids=["1.5m", "0.9m"])
def test_a_rendered_box_is_not_a_cylinder(pose):
    """The clutter scenario's white box seen from 0.9-1.5 m (at 5 m, with 1.5 cm of depth noise, its two faces
    pass for a 0.3 m cylinder: a known limit)."""
    from agents.scene import Label, camera_pose

    (position, yaw, pitch) = pose
    T = camera_pose(position, np.deg2rad(yaw), np.deg2rad(pitch))
    pts, cam = _rendered_pipe("clutter", 0, int(Label.BOX), T)
    assert pts.shape[0] > 500
    for origins in (cam, None):
        m = fit_pipe(pts, PlannerConfig(), origins=origins)
        assert m.shape != ShapeKind.CYLINDER, m.note


def test_a_quantised_pole_is_a_cylinder_on_its_own_noise_scale():
    """A lidar-like pole: 6 m long, r 0.1 m, coordinates rounded to 1.6 cm, in a map frame far from the origin."""
    rng = np.random.default_rng(3)
    t = rng.uniform(-3, 3, 2000)
    a = rng.uniform(-2.2, 2.2, 2000)
    p = np.c_[0.1 * np.cos(a), 0.1 * np.sin(a), t] + np.array([512.0, -230.0, 12.0])
    q = np.round(p / 0.016) * 0.016
    m = fit_pipe(q, PlannerConfig(max_radius=0.5))
    assert m.shape == ShapeKind.CYLINDER and m.inlier_ratio > 0.9 and abs(m.radius - 0.1) < 0.01


def test_the_ray_refinement_survives_points_at_their_camera_and_degenerate_systems():
    """Found by the accuracy benchmark on stereo frames (a LinAlgError from the Gauss-Newton solve): points at
    zero range and systems of one repeated ray must stop the refinement, never raise or go non-finite."""
    import warnings

    from services.planner.cylinder import Cylinder
    from services.planner.noise import NoiseModel, refine_along_rays

    cyl = Cylinder(np.array([2.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), 0.04)
    rng = np.random.default_rng(0)
    good = np.c_[np.full(50, 1.96), rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.01, 0.01, 50)]
    cases = [np.vstack([good, np.zeros((5, 3))]), np.tile([1.96, 0.0, 0.0], (20, 1))]
    for p in cases:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            out, _ = refine_along_rays(p, np.zeros_like(p), cyl, NoiseModel(0.005, 2.0, "test"))
        assert np.isfinite(out.c).all() and np.isfinite(out.d).all() and np.isfinite(out.r)


def test_one_knn_pca_gives_the_noise_spread_and_the_normals_numpy_finds():
    from scipy.spatial import cKDTree

    from services.planner.cylinder import knn_pca

    rng = np.random.default_rng(4)
    t, phi = rng.uniform(-0.5, 0.5, 3000), rng.uniform(0, np.pi, 3000)
    pool = np.column_stack([t, 0.04 * np.cos(phi), 0.04 * np.sin(phi)]) + rng.normal(0, 0.002, (3000, 3))
    tree = cKDTree(pool)
    spread, normals = knn_pca(pool[:400], 20, pool, tree)
    _, idx = tree.query(pool[:400], k=20)
    nb = pool[idx] - pool[idx].mean(axis=1, keepdims=True)
    values, vectors = np.linalg.eigh(nb.transpose(0, 2, 1) @ nb)  # numpy's, smallest first
    assert np.allclose(spread, np.sqrt(np.maximum(values[:, 0], 0.0) / 17), rtol=1e-6, atol=1e-9)
    reference = vectors[:, :, 0]
    assert np.allclose(np.abs(np.einsum("ij,ij->i", normals, reference)), 1.0, atol=1e-6)


def test_the_refusal_says_whether_the_cylinder_lowered_or_raised_the_cost():
    """A plane beating the cylinder is explained with the right sign: a cylinder that fits worse raises the cost."""
    from services.planner.shapes import classify

    rng = np.random.default_rng(4)
    p = np.column_stack([rng.uniform(-0.5, 0.5, 2000), rng.uniform(-0.04, 0.04, 2000), rng.normal(0, 0.002, 2000)])
    plane_like = np.abs(p[:, 2])  # the plane's own distances, as a cylinder as good as the plane would give
    sigma, band = 0.002, 0.006
    worse = plane_like + 0.004  # a cylinder off by two sigmas everywhere
    kind, note = classify(p, worse, rng, band, sigma, 0.6, None, 1.0, 0.9)
    assert kind == ShapeKind.PLANE
    assert "raises the cost by" in note and "lowers" not in note, note
    slightly = plane_like * 0.997  # a hair better than the plane (~10 sigma^2): not worth its two parameters (15)
    kind, note = classify(p, slightly, rng, band, sigma, 0.6, None, 1.0, 0.9)
    assert kind == ShapeKind.PLANE
    assert "lowers the cost by" in note and "not worth" in note, note


def test_the_planner_keeps_both_halves_that_perception_joins_across_a_gap() -> None:
    # Two vehicles see the two ends of a 3.4 m pipe; a 0.9 m stretch in the middle is unseen. Perception joins
    # pieces across up to merge_gap; the planner must not split them again (a campaign mission failed so).
    from services.perception.config import PerceptionConfig

    merge_gap = PerceptionConfig().shape.merge_gap
    assert CONFIG.extent_gap >= merge_gap
    gap = 0.9 * merge_gap
    truth = half_visible_pipe(0.04, 3.4, n_points=20000, noise_sigma=0.002, outlier_share=0.0, seed=4,
                              axis_direction=np.array([1.0, 0.0, 0.0]), axis_point=np.zeros(3),
                              camera=np.array([0.0, 0.0, -1.5]))  # fmt: skip
    seen = truth.points[np.abs(truth.points[:, 0]) > gap / 2]
    pipe = fit_pipe(seen, CONFIG)
    assert pipe.shape == ShapeKind.CYLINDER, pipe.note
    assert pipe.length > 3.3, f"kept {pipe.length:.2f} m of 3.4 m"
