"""Real scans in a map frame: each scan of ../shared/realscans turned, moved and shuffled, against its reference.

    python benchmarks/bench_realscans.py [--rotations 8] [--quick]

For each scan of ``tests/test_realscans.py`` (its reference cylinder and the priors a user gives), the fit in its
own sensor frame, then the same points turned by a random rotation, moved by up to 20 m and shuffled, written as a
PLY and read back as a user's file would be (a map frame: no sensor at the origin). A rotation passes when the
object is found and its fit is within 3 mm of the reference radius, 3 deg of its axis and 15 mm of its axis line
(the test's bounds). Prints one row per scan with the failures' reasons. ``--quick``: one rotation of two scans.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rotations", type=int, default=8, help="rotation seeds per scan (0 to N-1) [8]")
    ap.add_argument("--quick", action="store_true", help="one rotation of two scans")
    args = ap.parse_args(argv)

    import test_realscans as real  # the scans' cases, references and the map-frame check, shared with the tests

    cases = [c for c in real.CASES if c.name in ("sewer400", "pcl_jug")] if args.quick else real.CASES
    rotations = 1 if args.quick else args.rotations
    print(f"real scans from {real.REAL}, {rotations} map-frame rotation(s) each")
    print(f"{'scan':<14} {'sensor frame: radius / reference, axis':<40} {'map frame fits':<15} failures")
    t0 = time.perf_counter()
    for case in cases:
        _, points, found = real._segmented(case.name, case.colour)
        if found:
            dr, angle, _ = real._errors(case, points)
            sensor = f"{1000 * (case.radius + dr):.1f} / {1000 * case.radius:.1f} mm, {angle:.2f} deg"
        else:
            sensor = "not found"
        failures = []
        for seed in range(rotations):
            with tempfile.TemporaryDirectory() as tmp:
                try:
                    real.test_a_real_scan_in_a_map_frame_is_found_and_fits_its_reference(case.name, seed, Path(tmp))
                except AssertionError as exc:
                    failures.append(f"seed {seed}: {str(exc).split(':', 1)[-1].strip()[:70]}")
        passed = f"{rotations - len(failures)} / {rotations}"
        print(f"{case.name:<14} {sensor:<40} {passed:<15} {'; '.join(failures[:3])}")
    print(f"wall time {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
