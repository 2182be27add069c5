#!/usr/bin/env python
"""Soak ViewpointGrasp-v0: 2000 steps in one process; memory growth must stay under 50 MB and
no PyBullet connection may leak. Exit status 1 when either fails.

    python scripts/soak_env.py [--steps 2000] [--image-size 320x240] [--classifier untrained]
"""

from __future__ import annotations

import argparse
import json
import sys

from vpenv.bench.env import add_env_arguments, env_kwargs
from vpenv.bench.soak import soak


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000)
    add_env_arguments(parser)
    parser.add_argument("--recreate-every", type=int, default=0, help="also rebuild the env every N steps")
    parser.add_argument("--max-growth-mb", type=float, default=50.0)
    parser.add_argument("--warmup", type=int, default=50, help="steps before the memory baseline (default: 50)")
    args = parser.parse_args()
    result = soak(env_kwargs(args), args.steps, warmup=args.warmup, recreate_every=args.recreate_every, progress=True)
    print(json.dumps(result, indent=1))
    ok = result["growth_mb"] < args.max_growth_mb and result["connections_after"] == result["connections_before"]
    print(
        "PASS" if ok else "FAIL",
        f"memory growth {result['growth_mb']:.1f} MB (limit {args.max_growth_mb}), "
        f"connections before/during/after {result['connections_before']:.0f}/{result['connections_during']:.0f}/{result['connections_after']:.0f}",
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
