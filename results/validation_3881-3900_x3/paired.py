"""Paired comparison of `viper-sim eval` outputs run on the same maps, starts and team sizes.

python paired.py BASE_DIR OTHER_DIR [...]: for each OTHER and team size, the runs only OTHER clears
(gains) and the runs only BASE clears (losses); runs are matched by (map, n, run).
"""

import csv
import sys
from pathlib import Path


def load(folder: str) -> dict:
    with open(Path(folder) / "runs.csv", newline="") as f:
        return {(r["map"], r["n"], r["run"]): r["success"] == "1" for r in csv.DictReader(f)}


def main(base_dir: str, others: list[str]) -> None:
    base = load(base_dir)
    for other_dir in others:
        other = load(other_dir)
        for n in sorted({k[1] for k in base}, key=int):
            keys = [k for k in base if k[1] == n and k in other]
            gains = sum(other[k] and not base[k] for k in keys)
            losses = sum(base[k] and not other[k] for k in keys)
            print(f"{other_dir} n = {n}: {len(keys)} paired runs, gains {gains}, losses {losses}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
