#!/usr/bin/env python
"""Soak the robot world: R clutter rounds (a pile of 10, then up to 5 physical grasps with the
Panda, lifted objects removed) in one process; memory growth must stay under 50 MB and every
PyBullet connection must be closed at the end. Exit status 1 when either fails.

    python scripts/soak_robot.py [--rounds 200] [--grasps 5] [--recreate-every 0]
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings

from vpenv.bench.soak import robot_soak


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=200)
    parser.add_argument("--grasps", type=int, default=5, help="grasp attempts per round (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="round r pours pile seed + r (default 0)")
    parser.add_argument("--warmup", type=int, default=5, help="rounds before the memory baseline (default 5)")
    parser.add_argument("--recreate-every", type=int, default=0, help="also rebuild the scene every N rounds")
    parser.add_argument("--max-growth-mb", type=float, default=50.0)
    args = parser.parse_args()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the mug mesh is not watertight (said once per process)
        result = robot_soak(
            args.rounds, args.grasps, args.seed, args.warmup, recreate_every=args.recreate_every, progress=True
        )
    print(json.dumps(result, indent=1))
    ok = result["growth_mb"] < args.max_growth_mb and result["connections_after"] == result["connections_before"]
    print(
        "PASS" if ok else "FAIL",
        f"memory growth {result['growth_mb']:.1f} MB (peak {result['peak_growth_mb']:.1f}; limit "
        f"{args.max_growth_mb}) over {args.rounds} rounds, "
        f"{result['attempts']:.0f} grasps ({result['successes']:.0f} lifted), connections before/during/after "
        f"{result['connections_before']:.0f}/{result['connections_during']:.0f}/{result['connections_after']:.0f}",
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
