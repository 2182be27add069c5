"""``python -m vpenv.bench {render,detect,...}``: discover benchmark modules and run one."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

import vpenv.bench as _bench_pkg


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m vpenv.bench", description="vpenv benchmarks (print figures).")
    sub = parser.add_subparsers(dest="bench", metavar="BENCH")
    for info in sorted(pkgutil.iter_modules(_bench_pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{_bench_pkg.__name__}.{info.name}")
        if hasattr(module, "NAME") and hasattr(module, "run"):
            cmd = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
            module.add_arguments(cmd)
            cmd.set_defaults(_run=module.run)
    args = parser.parse_args(argv)
    if not hasattr(args, "_run"):
        parser.print_help()
        return 2
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
