"""Run the benchmarks, print one Markdown report, write results/REPORT.md and results/*.json.

Each benchmark's section is kept in results/NAME.md, so that `--only NAME` refreshes its own
section and REPORT.md still holds every benchmark (each section says its versions). A --quick
run never touches the committed results: it writes to runs/bench-quick/ (or --out DIR)."""

from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path

from dar_mujoco.files import write_text

# Imported lazily: the render benchmark must choose MuJoCo's GL backend before anything imports
# mujoco (benchmarks.common and every benchmark module do), see dar_mujoco/gl.py.
BENCHMARKS = ("agreement", "speed", "trajectories", "reproduction", "batch", "render", "gym")


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer states and repeats (under a minute)")
    parser.add_argument("--only", choices=sorted(BENCHMARKS), action="append", help="run only these")
    parser.add_argument(
        "--gl", default="auto", help="OpenGL backend of the render benchmark (auto, egl, osmesa)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        help="where the results go (default benchmarks/results; --quick: runs/bench-quick)",
    )
    args = parser.parse_args()
    names = args.only or BENCHMARKS
    if "render" in names:
        from dar_mujoco.tools.gl import select_backend

        select_backend(args.gl)
    from .common import QUICK_RESULTS, RESULTS, environment, set_out

    results = args.out or (QUICK_RESULTS if args.quick else RESULTS)
    set_out(results)

    env = environment()
    machine = (
        f"{env['cpu']}, {env['cores']} cores; dar-mujoco {env['dar_mujoco']}, mujoco {env['mujoco']}, "
        f"numpy {env['numpy']}{', quick' if args.quick else ''}"
    )
    results.mkdir(parents=True, exist_ok=True)
    printed = []
    for name in names:
        module = importlib.import_module(f".{name}", __package__)
        start = time.perf_counter()
        section = f"{module.run(quick=args.quick)}\n\n({time.perf_counter() - start:.1f} s; {machine})\n"
        write_text(results / f"{name}.md", section)
        printed.append(section)
    print("\n".join(printed))
    kept = [(results / f"{name}.md").read_text() for name in BENCHMARKS if (results / f"{name}.md").is_file()]
    write_text(results / "REPORT.md", "# dar-mujoco benchmark report\n\n" + "\n".join(kept))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
