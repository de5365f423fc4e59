"""Compare two ``runs.csv`` of the study sample by sample (issue 19 item 4: the one-file sweep against
the 28 files of issue 14).

    git show ecfab68:docs/study/interpolation/runs.csv > /tmp/runs_28_files.csv
    python docs/study/interpolation/compare.py /tmp/runs_28_files.csv docs/study/interpolation/runs.csv

Pairs the rows by (base, setting, sample, controller) and prints how many pair, the rows of only
one side, the largest absolute difference of each float column, and how many rows differ in an
integer column (steps) or the status.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

KEY = ("base", "setting", "sample", "controller")
FLOATS = ("size_j2", "payload_mass_kg", "disturbance1_scale", "disturbance1_time_s", "max_error_rad", "rms_error_rad",
          "rho_max")
INTS = ("saturated_steps", "position_bound_violations", "infeasible_steps")


def rows(path: Path) -> dict[tuple[str, ...], dict[str, str]]:
    return {tuple(r[k] for k in KEY): r for r in csv.DictReader(open(path))}


def main(old_path: Path, new_path: Path) -> None:
    old, new = rows(old_path), rows(new_path)
    both = sorted(set(old) & set(new))
    print(f"{len(both)} paired rows; only in {old_path.name} (old): {len(set(old) - set(new))}; "
          f"only in {new_path.name} (new): {len(set(new) - set(old))} {sorted({k[1] for k in set(new) - set(old)})}")
    for c in FLOATS:
        d = [abs(float(new[k][c]) - float(old[k][c])) for k in both if old[k][c] and new[k][c]]
        rel = [abs(float(new[k][c]) - float(old[k][c])) / max(abs(float(old[k][c])), 1e-300)
               for k in both if old[k][c] and new[k][c] and float(old[k][c]) != 0.0]
        print(f"  {c:<22} max |new - old| = {max(d, default=0.0):.3g}   max relative {max(rel, default=0.0):.3g}")
    for c in INTS + ("status",):
        diff = [k for k in both if old[k][c] != new[k][c]]
        print(f"  {c:<22} rows that differ: {len(diff)}" + (f"  e.g. {diff[:3]}" if diff else ""))


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
