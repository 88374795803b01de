"""Paper-scale environment sets: 10,000 environments per density D1–D4 for every robot, G = 32."""

from __future__ import annotations

import time

from cefsim.environments import DENSITY_PRESETS, generate_environments, reachable_density_range
from cefsim.robots import ROBOTS

COUNT, GRID, SEED = 10000, 32, 2


def main() -> None:
    generate_environments("al5d", 8, "D1", 1, 0)  # compile the numba kernels outside the timings
    print(f"environments: {COUNT} per density, G={GRID}, seed {SEED}")
    print(f"{'robot':8} {'reachable %':>16} {'density':>7} {'target %':>8} {'achieved %':>10} {'wall s':>7}")
    for robot in ROBOTS:
        low, high = reachable_density_range(robot, GRID)
        for label, target in DENSITY_PRESETS.items():
            start = time.perf_counter()
            envs = generate_environments(robot, GRID, label, COUNT, SEED)
            wall = time.perf_counter() - start
            print(
                f"{robot:8} {low:7.3f}–{high:7.2f} {label:>7} {target:8.1f} "
                f"{envs.density_percent:10.3f} {wall:7.2f}"
            )


if __name__ == "__main__":
    main()
