"""The campaign's seeded mission distribution: one random :class:`agents.missions.MissionBase` per seed.

Everything a mission is made of is drawn from one ``numpy.random.Generator`` seeded with the mission's own
seed (``mission_seed(campaign_seed, index)``), so any mission can be drawn again alone. What is drawn
(uniform unless said otherwise; world NED, metres and degrees):

- pipe: length 1-4 m, outer diameter 50-85 mm, heading -30..30 deg about the vertical (0: along east, as the
  shipped tank's), tilt -10..10 deg out of the horizontal, centre depth 1.8-3.0 m, centre moved +-0.3 m
  horizontally from (2, 0);
- the bar it rests on: a 1.6 m cross-bar under the pipe, perpendicular to it, within 0.15 m of the middle, its
  top 2.5 mm under the pipe, hung from the surface on two ropes (between the two vehicles, as in the shipped
  tank: further out its near rope would pass through a hull);
- an occluder (probability 0.3): a vertical post of radius 40-80 mm from the surface to the floor, 0.10-0.25 m
  in front of the pipe on the vehicles' side, within 0.15 m of the middle: between the two vehicles, where it
  hides part of the pipe from both cameras;
- water: a mix t in 0..1 of the clear and the turbid tank (attenuation, haze, depth and colour noise);
  marine snow (probability 0.3) of 50-300 particles per cubic metre;
- clutter (probability 0.4): the simulator's second pipe, float and box together, moved with the pipe and a
  further +-0.3 m horizontally;
- the camera model: stereo (SGBM) or fast, each with probability 0.5;
- stations: the vehicle file's layout (``agents/default_vehicles.toml``) turned and tilted with the pipe: each
  vehicle heads across the pipe (yaw = the pipe's heading), 1.1 m back from the axis and 1.2 m above the
  pipe point it hovers over, 0.85 m from the middle on its side; then each is off by +-0.15 m in x, y and z
  and +-10 deg in yaw (the vehicle knows where it is);
- arm mounts: each arm's true mount is off its configured one by +-2 mm per axis and +-0.5 deg per angle,
  which the vehicle does not know.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.missions import BarTable, MissionBase, PipeTable, PoseTable, TankTable, WaterTable

VEHICLES = ("alpha", "beta")
ARM = "bravo"
# the water of agents.scene's clean and turbid presets
CLEAR: dict[str, Any] = {
    "attenuation": (0.22, 0.06, 0.04), "backscatter_rgb": (20, 95, 115), "backscatter_coeff": 0.12,
    "depth_noise_k": 0.002, "colour_noise": 3.0, "min_contrast": 0.05,
}  # fmt: skip
TURBID: dict[str, Any] = {
    "attenuation": (0.45, 0.18, 0.16), "backscatter_rgb": (30, 105, 105), "backscatter_coeff": 0.35,
    "depth_noise_k": 0.003, "colour_noise": 5.0, "min_contrast": 0.08,
}  # fmt: skip
STATION_ERROR_M = 0.15
STATION_ERROR_YAW_DEG = 10.0
MOUNT_ERROR_M = 0.002
MOUNT_ERROR_DEG = 0.5
P_OCCLUDER = 0.3
P_SNOW = 0.3
P_CLUTTER = 0.4
P_STEREO = 0.5
BACK_FROM_AXIS = 1.1  # vehicle origin behind the pipe axis, horizontally [m]
ABOVE_PIPE = 1.2  # vehicle origin above the pipe point it hovers over [m]
LATERAL = 0.85  # that point's distance from the pipe's middle [m]
BAR_SPAN = 0.15  # the bar and the post stand within this of the pipe's middle, along it [m]


def mission_seed(campaign_seed: int, index: int) -> int:
    """The seed of mission ``index`` of a campaign (63 bits, from numpy's SeedSequence)."""
    if campaign_seed < 0 or index < 0:
        raise ValueError(f"seeds and indices must be >= 0, got seed {campaign_seed}, index {index}")
    return int(np.random.SeedSequence((campaign_seed, index)).generate_state(1, np.uint64)[0] >> np.uint64(1))


def _rz(psi: float) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _mix(t: float) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, a in CLEAR.items():
        b: Any = TURBID[k]
        if isinstance(a, tuple):
            v = tuple(float(x + t * (y - x)) for x, y in zip(a, b, strict=True))
            out[k] = tuple(round(x) for x in v) if k == "backscatter_rgb" else v
        else:
            out[k] = float(a + t * (b - a))  # type: ignore[operator]
    return out


def _t(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def draw(seed: int, name: str | None = None) -> tuple[MissionBase, dict[str, Any]]:
    """The mission of ``seed`` and the parameters drawn for it (JSON-ready, degrees where named ``_deg``)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform
    L = float(u(1.0, 4.0))
    od = float(u(0.050, 0.085))
    heading = float(u(-30.0, 30.0))
    tilt = float(u(-10.0, 10.0))
    depth = float(u(1.8, 3.0))
    shift = u(-0.3, 0.3, 2)
    bar_at = float(u(-BAR_SPAN, BAR_SPAN))
    occluder = bool(u() < P_OCCLUDER)
    occ = {"radius": float(u(0.04, 0.08)), "front": float(u(0.10, 0.25)), "at": float(u(-BAR_SPAN, BAR_SPAN))}
    turbidity = float(u(0.0, 1.0))
    snow = float(u(50.0, 300.0)) if u() < P_SNOW else 0.0
    clutter = bool(u() < P_CLUTTER)
    clutter_shift = u(-0.3, 0.3, 2)
    camera = "stereo" if u() < P_STEREO else "fast"
    errors = {v: (u(-STATION_ERROR_M, STATION_ERROR_M, 3), float(u(-1, 1) * STATION_ERROR_YAW_DEG)) for v in VEHICLES}
    mounts = {v: (u(-MOUNT_ERROR_M, MOUNT_ERROR_M, 3), u(-MOUNT_ERROR_DEG, MOUNT_ERROR_DEG, 3)) for v in VEHICLES}

    psi, tau = np.radians(heading), np.radians(tilt)
    R = _rz(psi)
    f = R @ [1.0, 0.0, 0.0]  # from the vehicles towards the pipe, horizontal
    a_h = R @ [0.0, 1.0, 0.0]  # the pipe's horizontal direction (east at heading 0)
    axis = np.cos(tau) * a_h + np.array([0.0, 0.0, np.sin(tau)])
    centre = np.array([2.0 + shift[0], shift[1], depth])
    r = od / 2

    def on_axis(s: float) -> np.ndarray:  # the axis point s metres from the centre
        return centre + s * axis

    bar_r = 0.02
    bar_c = on_axis(bar_at) + np.array([0.0, 0.0, r + bar_r + 0.0025])
    bars = [BarTable(a=_t(bar_c - 0.8 * f), b=_t(bar_c + 0.8 * f), radius=bar_r, ropes=True)]
    if occluder:
        foot = on_axis(occ["at"]) - occ["front"] * f
        bars.append(BarTable(a=(float(foot[0]), float(foot[1]), 0.0), b=(float(foot[0]), float(foot[1]), 4.0),
                             radius=occ["radius"], ropes=False))  # fmt: skip
    water = WaterTable(**_mix(turbidity), snow_density=snow)
    offset = (float(centre[0] - 2.0 + clutter_shift[0]), float(centre[1] + clutter_shift[1]), float(centre[2] - 2.0))
    tank = TankTable(
        pipe=PipeTable(length=L, outer_diameter=od, center=_t(centre), axis=_t(axis)),
        bars=tuple(bars),
        clutter=clutter,
        clutter_offset=offset,
        water=water,
    )
    lateral = LATERAL
    stations: dict[str, PoseTable] = {}
    for v, side in zip(VEHICLES, (-1.0, 1.0), strict=True):
        over = on_axis(side * lateral / np.cos(tau))
        xyz = over - BACK_FROM_AXIS * f - np.array([0.0, 0.0, ABOVE_PIPE])
        d_xyz, d_yaw = errors[v]
        stations[v] = PoseTable(xyz=_t(xyz + d_xyz), rpy=(0.0, 0.0, float(psi + np.radians(d_yaw))))
    mount_errors = {f"{v}/{ARM}": PoseTable(xyz=_t(mounts[v][0]), rpy=_t(np.radians(mounts[v][1]))) for v in VEHICLES}
    mission = MissionBase(
        name=name or f"campaign-{seed}",
        description="a random campaign mission",
        scene=tank,
        camera=camera,  # type: ignore[arg-type]
        stations=stations,
        mount_errors=mount_errors,
        seed=int(seed % 2**31),
        expect="grasped",
    )
    params: dict[str, Any] = {
        "pipe_length": L,
        "outer_diameter": od,
        "heading_deg": heading,
        "tilt_deg": tilt,
        "depth": depth,
        "centre_shift": [float(shift[0]), float(shift[1])],
        "bar_at": bar_at,
        "occluder": {**occ, "present": occluder},
        "turbidity": turbidity,
        "snow_density": snow,
        "clutter": clutter,
        "camera": camera,
        "station_errors": {v: {"xyz": [float(x) for x in e[0]], "yaw_deg": e[1]} for v, e in errors.items()},
        "mount_errors": {
            f"{v}/{ARM}": {"xyz": [float(x) for x in m[0]], "rpy_deg": [float(x) for x in m[1]]}
            for v, m in mounts.items()
        },
    }
    return mission, params
