"""The simulated test tank: walls, floor, water surface, a suspended bar, the pipe and optional clutter.

World frame is NED (x north, y east, z down). Default geometry (metres):

- Tank: x in [-2, 6], y in [-4, 4]; the water surface is the plane z = 0, the floor is z = 4.
- Camera (see :meth:`Scenario.T_world_camera`): at (0, 0, 1.0), looking north, pitched 12 degrees down.
- Pipe: 2.5 m long, 0.075 m outer diameter (fits the Bravo 7 jaw, which closes on up to ~80-90 mm), centre
  (2.0, 0, 2.0) -- about 1 m below the camera height and 2.2 m from it -- axis along world y (east), yellow.
- Bar: a 0.02 m radius horizontal bar along x just under the pipe centre, hung from the surface on two ropes
  (the thesis' "pipe on a suspended bar", section 4.2.1).
- Clutter (optional): a red second pipe hung 0.6 m below and behind the pipe, a white box on the floor, a
  yellowish float (a 0.15 m radius sphere) in mid water beyond the pipe's east end.

Every mesh carries a ground-truth :class:`Label`; :func:`build_tank` returns the raycasting scene with a
lookup from Open3D geometry id to label, albedo and surface texture (:data:`TEXTURES`, used by the stereo
camera only). :func:`scenario_at_range` moves a scenario's pipe, and what hangs with it, to a given range.
:data:`SCENARIOS` holds the named presets; water optics live in :class:`Water` (used by :mod:`agents.camera`):

- ``clean``: the defaults above, clear water; ``turbid``: about twice the attenuation, thicker haze, more depth
  noise; ``marine_snow``: clear water with 300 particles per cubic metre (about 6 % of the pixels);
  ``occluded``: a 0.16 m thick vertical post at (1.2, 0.3) in front of the pipe, which splits it in two;
  ``clutter``: the three clutter objects; ``far``: the pipe centre at (3.87, 0, 2.0), 4.0 m from the camera;
  ``no_pipe``: the clutter without the pipe.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from agents.sim_names import SCENARIO_NAMES
from agents.texture import Texture

if TYPE_CHECKING:
    import open3d as o3d


class Label(IntEnum):
    """Ground-truth label of a pixel of the simulated camera."""

    NONE = 0  # no valid point (no hit, dropout, beyond visibility)
    PIPE = 1
    WALL = 2
    FLOOR = 3
    SURFACE = 4
    BAR = 5
    OTHER_PIPE = 6
    BOX = 7
    FLOAT = 8
    SNOW = 9
    EDGE = 10  # a stereo flying pixel: depth and colour mixed between two surfaces at a depth edge


RGB = tuple[int, int, int]


@dataclass(frozen=True)
class Water:
    """Optics of the water and noise of the stereo camera.

    Colour model per channel c over range ``r``, the common simplified image-formation model (direct signal
    attenuated by Beer-Lambert plus backscatter; Akkaynak & Treibitz, CVPR 2018, discuss and revise it):
    ``I = albedo * shading * exp(-attenuation[c] * r) + B[c] * (1 - exp(-backscatter_coeff * r))``, with
    ``B = backscatter_rgb``. Red is attenuated first. Depth noise is stereo-like, ``sigma = depth_noise_k * z**2``
    (triangulation error grows with the square of depth).
    """

    attenuation: tuple[float, float, float] = (0.22, 0.06, 0.04)  # per channel r, g, b [1/m]
    backscatter_rgb: RGB = (20, 95, 115)  # colour of the water at infinite range
    backscatter_coeff: float = 0.12  # how fast the haze builds up [1/m]
    depth_noise_k: float = 0.002  # depth sigma = k * z**2 [1/m]
    colour_noise: float = 3.0  # sigma of additive colour noise [levels of 255]
    grazing_cos: float = 0.12  # |cos(incidence)| below which a point is always dropped
    grazing_soft_cos: float = 0.30  # dropout probability falls linearly to 0 at this |cos|
    random_dropout: float = 0.01  # share of pixels dropped at random (stereo matching failures)
    max_range: float = 10.0  # stereo range limit [m]
    min_contrast: float = 0.05  # a point is dropped when exp(-mean(attenuation) * r) falls below this
    flying_pixels: float = 0.5  # probability that the far pixel of a depth edge is a flying pixel
    edge_jump: float = 0.05  # a depth edge: neighbours whose depths differ by this share of the nearer
    snow_density: float = 0.0  # marine-snow particles per cubic metre of water in the view
    snow_radius: float = 0.004  # particle radius [m]
    snow_max_range: float = 4.0  # particles are placed up to this range [m]


@dataclass(frozen=True)
class PipeSpec:
    """A straight pipe (a closed cylinder)."""

    length: float = 2.5  # [m]
    outer_diameter: float = 0.075  # [m]
    center: tuple[float, float, float] = (2.0, 0.0, 2.0)  # world [m]
    axis: tuple[float, float, float] = (0.0, 1.0, 0.0)  # world, need not be unit
    colour: RGB = (235, 205, 25)  # albedo, yellow paint


@dataclass(frozen=True)
class BarSpec:
    """A cylindrical bar from ``a`` to ``b`` (world [m]), optionally hung from the surface on ropes."""

    a: tuple[float, float, float] = (1.2, 0.0, 2.06)
    b: tuple[float, float, float] = (2.8, 0.0, 2.06)
    radius: float = 0.02
    ropes: bool = True
    colour: RGB = (110, 110, 115)


@dataclass(frozen=True)
class Scenario:
    """A named simulated situation: the tank contents, the water and the camera pose."""

    name: str
    description: str
    pipe: PipeSpec | None = field(default_factory=PipeSpec)
    bars: tuple[BarSpec, ...] = (BarSpec(),)
    clutter: bool = False
    clutter_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the clutter moved by this, world [m]
    water: Water = field(default_factory=Water)
    camera_position: tuple[float, float, float] = (0.0, 0.0, 1.0)  # world [m]
    camera_yaw: float = 0.0  # heading of the optical axis about world z, 0 = north [rad]
    camera_pitch: float = float(np.deg2rad(12.0))  # downward tilt of the optical axis [rad]

    def T_world_camera(self) -> np.ndarray:
        """(4, 4) pose of the camera optical frame (z forward, x right, y down) in world."""
        return camera_pose(self.camera_position, self.camera_yaw, self.camera_pitch)


def camera_pose(position: tuple[float, float, float], yaw: float, pitch: float) -> np.ndarray:
    """(4, 4) T_world_camera for an optical frame at ``position`` looking along heading ``yaw``, tilted
    ``pitch`` down (positive pitch looks towards the floor)."""
    # Level camera looking north: optical z = world x, optical x (right) = world y, optical y = world z.
    R_level = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    cp, sp = np.cos(pitch), np.sin(pitch)
    R_pitch = np.array([[1.0, 0.0, 0.0], [0.0, cp, sp], [0.0, -sp, cp]])  # about optical x, nose down
    cy, sy = np.cos(yaw), np.sin(yaw)
    R_yaw = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])  # about world z (down)
    T = np.eye(4)
    T[:3, :3] = R_yaw @ R_level @ R_pitch
    T[:3, 3] = position
    return T


TANK_X = (-2.0, 6.0)
TANK_Y = (-4.0, 4.0)
TANK_DEPTH = 4.0  # floor at z = TANK_DEPTH; surface at z = 0
WALL_COLOUR: RGB = (60, 120, 190)  # blue painted walls
FLOOR_COLOUR: RGB = (150, 155, 160)  # grey concrete
SURFACE_COLOUR: RGB = (200, 230, 240)  # the underside of the surface, bright from the daylight


@dataclass
class Tank:
    """A built scene: the Open3D raycasting scene and per-geometry label and albedo."""

    scene: o3d.t.geometry.RaycastingScene
    labels: np.ndarray  # (G,) int, Label per geometry id
    albedo: np.ndarray  # (G, 3) float, albedo per geometry id in [0, 1]
    textures: tuple[Texture, ...] = ()  # (G,) surface texture per geometry id (the stereo camera's)


TEXTURES: dict[Label, Texture] = {
    # What the stereo camera's block matcher gets to see on each kind of surface (agents/texture.py).
    Label.WALL: Texture("tiles", scale=0.25, contrast=0.25),  # tiled tank walls, grout lines
    Label.FLOOR: Texture("concrete", scale=0.04, contrast=0.35),
    Label.SURFACE: Texture("mottle", scale=0.4, contrast=0.04),  # the bright underside: nearly featureless
    Label.PIPE: Texture("mottle", scale=0.015, contrast=0.12),  # paint with mild mottling
    Label.BAR: Texture("mottle", scale=0.03, contrast=0.15),
    Label.OTHER_PIPE: Texture("mottle", scale=0.03, contrast=0.12),
    Label.BOX: Texture("plain"),  # a smooth white box: textureless
    Label.FLOAT: Texture("mottle", scale=0.05, contrast=0.10),
}


def _cylinder(a: np.ndarray, b: np.ndarray, radius: float, resolution: int = 48) -> Any:
    import open3d as o3d

    axis = b - a
    length = float(np.linalg.norm(axis))
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=radius, height=length, resolution=resolution)
    z = axis / length  # the Open3D cylinder is along its local z, centred at the origin
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = (a + b) / 2.0
    mesh.transform(T)
    return mesh


def _box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> Any:
    import open3d as o3d

    size = np.subtract(hi, lo)
    mesh = o3d.geometry.TriangleMesh.create_box(width=size[0], height=size[1], depth=size[2])
    mesh.translate(np.asarray(lo, dtype=float))
    return mesh


def _quad(corners: np.ndarray) -> Any:
    """A two-triangle rectangle from four (4, 3) corners in order."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh()
    mesh.vertices = o3d.utility.Vector3dVector(corners)
    mesh.triangles = o3d.utility.Vector3iVector(np.array([[0, 1, 2], [0, 2, 3]]))
    return mesh


def _environment() -> list[tuple[Any, Label, RGB]]:
    (x0, x1), (y0, y1), d = TANK_X, TANK_Y, TANK_DEPTH
    q = np.array
    return [
        (_quad(q([[x0, y0, d], [x1, y0, d], [x1, y1, d], [x0, y1, d]])), Label.FLOOR, FLOOR_COLOUR),
        (_quad(q([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])), Label.SURFACE, SURFACE_COLOUR),
        (_quad(q([[x1, y0, 0], [x1, y1, 0], [x1, y1, d], [x1, y0, d]])), Label.WALL, WALL_COLOUR),
        (_quad(q([[x0, y0, 0], [x0, y1, 0], [x0, y1, d], [x0, y0, d]])), Label.WALL, WALL_COLOUR),
        (_quad(q([[x0, y0, 0], [x1, y0, 0], [x1, y0, d], [x0, y0, d]])), Label.WALL, WALL_COLOUR),
        (_quad(q([[x0, y1, 0], [x1, y1, 0], [x1, y1, d], [x0, y1, d]])), Label.WALL, WALL_COLOUR),
    ]


def _pipe_mesh(pipe: PipeSpec) -> Any:
    c = np.asarray(pipe.center, dtype=float)
    u = np.asarray(pipe.axis, dtype=float)
    u = u / np.linalg.norm(u)
    return _cylinder(c - u * pipe.length / 2, c + u * pipe.length / 2, pipe.outer_diameter / 2, 64)


def _clutter(offset: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> list[tuple[Any, Label, RGB]]:
    """The clutter objects, moved by ``offset`` (the box on the floor only horizontally, kept inside the tank)."""
    import open3d as o3d

    d = np.asarray(offset, dtype=float)
    centre = tuple((np.array([2.5, -0.4, 2.6]) + d).tolist())
    other = PipeSpec(length=1.5, outer_diameter=0.09, center=centre, axis=(0.3, 1.0, 0.0))
    ball = o3d.geometry.TriangleMesh.create_sphere(radius=0.15, resolution=24)
    ball.translate(np.array([2.6, 1.6, 2.3]) + d)
    bx = float(np.clip(d[0], TANK_X[0] + 0.05 - 4.0, TANK_X[1] - 0.05 - 4.5))
    by = float(np.clip(d[1], TANK_Y[0] + 0.05 - 0.6, TANK_Y[1] - 0.05 - 1.2))
    return [
        (_pipe_mesh(other), Label.OTHER_PIPE, (200, 40, 35)),  # red
        (_box((4.0 + bx, 0.6 + by, 3.55), (4.5 + bx, 1.2 + by, 4.0)), Label.BOX, (220, 220, 215)),  # white
        (ball, Label.FLOAT, (225, 200, 70)),  # yellowish buoy
    ]


def build_tank(scenario: Scenario) -> Tank:
    """The raycasting scene of ``scenario`` with each geometry's label and albedo."""
    import open3d as o3d

    parts = _environment()
    for bar in scenario.bars:
        a, b = np.asarray(bar.a, dtype=float), np.asarray(bar.b, dtype=float)
        parts.append((_cylinder(a, b, bar.radius, 24), Label.BAR, bar.colour))
        if bar.ropes:
            for end in (a, b):
                parts.append((_cylinder(end * [1, 1, 0], end, 0.006, 8), Label.BAR, bar.colour))
    if scenario.pipe is not None:
        parts.append((_pipe_mesh(scenario.pipe), Label.PIPE, scenario.pipe.colour))
    if scenario.clutter:
        parts.extend(_clutter(scenario.clutter_offset))

    scene = o3d.t.geometry.RaycastingScene()
    labels: list[int] = []
    albedo: list[np.ndarray] = []
    for mesh, label, colour in parts:
        gid = scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
        if gid != len(labels):
            raise RuntimeError(f"Open3D gave geometry id {gid}, expected {len(labels)}")
        labels.append(int(label))
        albedo.append(np.asarray(colour, dtype=float) / 255.0)
    textures = tuple(TEXTURES.get(Label(lab), Texture()) for lab in labels)
    return Tank(scene=scene, labels=np.asarray(labels), albedo=np.asarray(albedo), textures=textures)


def _scenarios() -> dict[str, Scenario]:
    clean = Scenario("clean", "clear water, pipe on its suspended bar 2.2 m ahead, no clutter")
    turbid = Water(
        attenuation=(0.45, 0.18, 0.16),
        backscatter_rgb=(30, 105, 105),
        backscatter_coeff=0.35,
        depth_noise_k=0.003,
        colour_noise=5.0,
        min_contrast=0.08,
    )
    snow = replace(Water(), snow_density=300.0, depth_noise_k=0.0025)
    occluder = BarSpec(a=(1.2, 0.3, 0.0), b=(1.2, 0.3, 4.0), radius=0.08, ropes=False, colour=(90, 90, 95))
    far_pipe = replace(PipeSpec(), center=(3.87, 0.0, 2.0))
    far_bar = BarSpec(a=(3.1, 0.0, 2.06), b=(4.6, 0.0, 2.06))
    return {
        s.name: s
        for s in (
            clean,
            Scenario("turbid", "turbid water: stronger attenuation, haze and depth noise", water=turbid),
            Scenario("marine_snow", "clear water full of marine snow particles", water=snow),
            Scenario("occluded", "a thick vertical post in front of the pipe", bars=(BarSpec(), occluder)),
            Scenario("clutter", "a red pipe, a white box and a yellowish float near the pipe", clutter=True),
            Scenario("far", "the pipe 4 m from the camera, colour attenuated", pipe=far_pipe, bars=(far_bar,)),
            Scenario("no_pipe", "the tank with clutter but without the pipe", pipe=None, clutter=True),
        )
    }


SCENARIOS: dict[str, Scenario] = _scenarios()
"""Named scenario presets: clean, turbid, marine_snow, occluded, clutter, far, no_pipe."""
if tuple(SCENARIOS) != SCENARIO_NAMES:
    raise ImportError(f"agents.sim_names.SCENARIO_NAMES {SCENARIO_NAMES} does not name the scenes {tuple(SCENARIOS)}")


def pipe_range(scenario: Scenario) -> float:
    """Distance from the camera to the pipe's centre [m]."""
    if scenario.pipe is None:
        raise ValueError(f"scenario {scenario.name!r} has no pipe")
    return float(np.linalg.norm(np.subtract(scenario.pipe.center, scenario.camera_position)))


def scenario_at_range(scenario: str | Scenario, r: float) -> Scenario:
    """``scenario`` with its pipe moved along the line of sight from the camera through the pipe's centre so
    that the centre is ``r`` metres from the camera (the pipe stays where it is in the image, smaller or larger).

    What is around the pipe moves with it: the bars it hangs from (their ropes still reach the surface) and the
    clutter by the same displacement; a standing post (a bar without ropes, the ``occluded`` scenario's) keeps
    its share of the horizontal distance between camera and pipe, so it stays in front. Named ``NAME@Rm``."""
    sc = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    r0 = pipe_range(sc)
    assert sc.pipe is not None
    cam = np.asarray(sc.camera_position, dtype=float)
    centre = cam + (np.asarray(sc.pipe.center, dtype=float) - cam) * (r / r0)
    d = centre - np.asarray(sc.pipe.center, dtype=float)
    half = sc.pipe.outer_diameter
    inside = TANK_X[0] < centre[0] < TANK_X[1] and TANK_Y[0] < centre[1] < TANK_Y[1]
    if not (r > 0.3 and inside and half < centre[2] < TANK_DEPTH - half):
        raise ValueError(f"pipe of {sc.name!r} at {r:g} m from the camera would be outside the tank (or too near)")

    def moved(bar: BarSpec) -> BarSpec:
        if bar.ropes:
            return replace(bar, a=tuple((np.asarray(bar.a) + d).tolist()), b=tuple((np.asarray(bar.b) + d).tolist()))
        k = r / r0  # a standing post: scale its horizontal offset from the camera

        def post(p: tuple[float, float, float]) -> tuple[float, float, float]:
            return (cam[0] + k * (p[0] - cam[0]), cam[1] + k * (p[1] - cam[1]), p[2])

        return replace(bar, a=post(bar.a), b=post(bar.b))

    return replace(
        sc,
        name=f"{sc.name}@{r:g}m",
        description=f"{sc.description}; pipe moved to {r:g} m",
        pipe=replace(sc.pipe, center=tuple(centre.tolist())),
        bars=tuple(moved(b) for b in sc.bars),
        clutter_offset=tuple((np.asarray(sc.clutter_offset) + d).tolist()),
    )
