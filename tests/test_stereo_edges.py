"""A stereo matcher's depth edges and the fitted radius: render (SGBM) -> perception -> fit, at 2 m.

Block matching gives pixels beside a foreground object the object's depth on one side of it (its window holds
the object's texture) and drops pixels of the object on the other (the background there is hidden from the
second camera): on the simulator's rig (block_size 5, fx 460 px, 4.3 mm per pixel at 2 m) the clean tank's pipe
shows a tail of such points up to ~5 px beyond one limb and loses ~2 px inside the other. Its outline, and the
radius the fit takes from it, come out wrong by a few millimetres either way, and the points beyond the limb put
arc where no camera can see."""

from __future__ import annotations

import pytest
from stereo_frames import perceive_clean_stereo_frame

from services.planner import PlannerConfig
from services.planner.planning import plan


@pytest.mark.xfail(strict=True, reason="known defect: the matcher's fattened and thinned edges set the outline")
@pytest.mark.parametrize("radius", [0.0375, 0.0417])
def test_a_stereo_frame_at_two_metres_gives_the_radius_within_two_millimetres(radius: float):
    """The 75 mm pipe's fit comes out 3.6 mm wide (its silhouette agrees); the 83.4 mm pipe's cluster is refused
    by perception, 230 deg of arc where one camera sees at most 220 deg (fit radius 46.8 mm)."""
    _, pc = perceive_clean_stereo_frame(2.0, radius=radius)
    assert pc.found, pc.reason[:300]
    res = plan(pc.points.xyz(), PlannerConfig(), origins=pc.ray_origins())
    assert res.candidates, res.pipe.note
    assert abs(res.pipe.radius - radius) <= 0.002, f"{1000 * res.pipe.radius:.1f} mm for {1000 * radius:.1f} mm"
