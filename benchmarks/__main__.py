"""Run the benchmarks, print one Markdown report, write results/REPORT.md and results/*.json."""

from __future__ import annotations

import argparse
import os
import time

from . import agreement
from .common import RESULTS, environment

BENCHMARKS = {"agreement": agreement.run}


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer states and repeats (under a minute)")
    parser.add_argument("--only", choices=sorted(BENCHMARKS), action="append", help="run only these")
    args = parser.parse_args()
    env = environment()
    sections = [
        f"# dar-mujoco benchmark report\n\n{env['cpu']}, {env['cores']} cores; dar-mujoco "
        f"{env['dar_mujoco']}, mujoco {env['mujoco']}, numpy {env['numpy']}"
    ]
    for name in args.only or BENCHMARKS:
        start = time.perf_counter()
        sections.append(BENCHMARKS[name](quick=args.quick) + f"\n\n({time.perf_counter() - start:.1f} s)")
    report = "\n\n".join(sections) + "\n"
    print(report)
    RESULTS.mkdir(parents=True, exist_ok=True)
    tmp = RESULTS / "REPORT.md.tmp"
    tmp.write_text(report)
    os.replace(tmp, RESULTS / "REPORT.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
