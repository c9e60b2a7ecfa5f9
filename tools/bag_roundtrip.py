"""Issue #17, acceptance 1: a simulated scene through ROS bags gives the same map as the files.

Renders SCENARIO (default the demo's paper-mapping, 60 s) with ``soundmap sim render --bag`` as a
ROS 1 bag and as a ROS 2 MCAP bag (and a ROS 2 .db3 bag with --db3), array mounted at
base_link -> mic_array = (0.1 m, 0.05 m, yaw 30 deg), then runs ``soundmap run`` on:

  tf      files: --audio audio.wav --poses poses.csv        bags: --bag B (poses from /tf)
  filter  files: --odometry --scans --map --start (poses.csv's first row)
          bags:  --bag B --poses-from filter (/odom + /scan + /map, start from /tf)

and prints, per bag and pose source, whether map.json is byte-identical to the file route's and
the largest difference of any number in it (and the same for estimates.csv, observations.csv,
poses.csv). Every run is its own ``soundmap`` process, as a user runs it.

    .venv/bin/python tools/bag_roundtrip.py [--scenario S] [--duration S] [--work DIR] [--db3]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SOUNDMAP = [sys.executable, "-m", "soundmap"]
COMPARED = ("map.json", "estimates.csv", "observations.csv", "poses.csv")


def json_difference(a, b, path: str = "") -> tuple[float, list[str]]:
    """(largest |a - b| over all numbers, paths where the structure or a string differs)."""
    if isinstance(a, dict) and isinstance(b, dict):
        worst, bad = 0.0, ([path + " (keys)"] if a.keys() != b.keys() else [])
        for k in a.keys() & b.keys():
            w, m = json_difference(a[k], b[k], f"{path}.{k}")
            worst, bad = max(worst, w), bad + m
        return worst, bad
    if isinstance(a, list) and isinstance(b, list):
        worst, bad = 0.0, ([f"{path} (length {len(a)} vs {len(b)})"] if len(a) != len(b) else [])
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            w, m = json_difference(x, y, f"{path}[{i}]")
            worst, bad = max(worst, w), bad + m
        return worst, bad
    num = (int, float)
    if isinstance(a, num) and isinstance(b, num) and not isinstance(a, bool):
        d = abs(float(a) - float(b))
        return (d if math.isfinite(d) else (0.0 if a == b or (a != a and b != b) else math.inf)), []
    return 0.0, ([] if a == b else [path])


def csv_difference(a: Path, b: Path) -> tuple[float, list[str], int]:
    """(largest difference, cells that are not numbers and differ, number of cells that differ
    by one unit of their last printed digit: the CSVs round, so values within 1e-15 of a
    rounding boundary print differently)."""
    ra, rb = list(csv.reader(a.open())), list(csv.reader(b.open()))
    if len(ra) != len(rb):
        return 0.0, [f"{a.name}: {len(ra)} vs {len(rb)} rows"], 0
    worst, bad, last_digit = 0.0, [], 0
    for i, (x, y) in enumerate(zip(ra, rb, strict=True)):
        for j, (u, v) in enumerate(zip(x, y, strict=False)):
            if u == v:
                continue
            try:
                d = abs(float(u) - float(v))
            except ValueError:
                bad.append(f"{a.name} row {i} col {j}: {u!r} vs {v!r}")
                continue
            decimals = max(len(u.partition(".")[2]), len(v.partition(".")[2]))
            if "e" not in u.lower() and d <= 1.0001 * 10.0 ** -decimals:
                last_digit += 1
            else:
                worst = max(worst, d)
    return worst, bad, last_digit


def compare(ref: Path, other: Path) -> dict[str, tuple[bool, float, list[str], int]]:
    out = {}
    for name in COMPARED:
        same = (ref / name).read_bytes() == (other / name).read_bytes()
        if name.endswith(".json"):
            w, bad = json_difference(json.loads((ref / name).read_text()),
                                     json.loads((other / name).read_text()))
            out[name] = (same, w, bad, 0)
        else:
            out[name] = (same, *csv_difference(ref / name, other / name))
    return out


def soundmap(*args: object) -> float:
    t0 = time.perf_counter()
    r = subprocess.run([*SOUNDMAP, *map(str, args)], capture_output=True, text=True)
    if r.returncode:
        sys.exit(f"soundmap {' '.join(map(str, args))} failed:\n{r.stdout}\n{r.stderr}")
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="paper-mapping")
    ap.add_argument("--duration", type=float, help="seconds (default: the scenario's)")
    ap.add_argument("--work", type=Path, help="folder for the renders and runs (default: a "
                    "temporary folder, removed at the end)")
    ap.add_argument("--db3", action="store_true", help="also a ROS 2 sqlite3 (.db3) bag")
    args = ap.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="bag-roundtrip-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        dur = ["--duration", args.duration] if args.duration else []
        sim = work / "sim"
        bags = {"ROS 1 .bag": work / "scene.bag", "ROS 2 mcap": work / "scene_mcap"}
        if args.db3:
            bags["ROS 2 db3"] = work / "scene_db3"
        first = True
        for kind, path in bags.items():
            storage = ["--bag-storage", "sqlite3"] if "db3" in kind else []
            dt = soundmap("sim", "render", args.scenario, *dur, "--out", sim,
                          *([] if first else ["--force"]), "--bag", path, *storage)
            print(f"rendered {kind}: {path} [{dt:.1f} s]")
            first = False
        with (sim / "poses.csv").open() as f:
            row = list(csv.reader(f))[1]
        start = ",".join(repr(float(v)) for v in row[1:4])
        common = ["--array", "soundmap32"]
        runs = {
            "tf": (["--audio", sim / "audio.wav", "--poses", sim / "poses.csv"], []),
            "filter": (["--audio", sim / "audio.wav", "--odometry", sim / "odometry.csv",
                        "--scans", sim / "scans.npz", "--map", sim / "map.yaml",
                        f"--start={start}"], ["--poses-from", "filter"]),
        }
        worst_all = 0.0
        all_identical = True
        print()
        print(f"{'poses':7s} {'bag':11s} {'file':>6s} {'bag':>6s}  "
              + "  ".join(f"{n:>22s}" for n in COMPARED))
        for how, (file_args, bag_args) in runs.items():
            ref = work / f"file_{how}"
            t_file = soundmap("run", *common, *file_args, "--out", ref)
            for kind, path in bags.items():
                out = work / f"{path.name}_{how}"
                t_bag = soundmap("run", *common, "--bag", path, *bag_args, "--out", out)
                res = compare(ref, out)
                cells = []
                for name in COMPARED:
                    same, w, bad, last = res[name]
                    worst_all = max(worst_all, w)
                    all_identical &= same
                    rounding = f"{last} last digits" if last else ""
                    cells.append("identical" if same else
                                 (f"max diff {w:.1e}" if w or not last else rounding)
                                 + (f" +{len(bad)} strings" if bad else ""))
                    if bad:
                        print(f"  {how} {kind} {name}: {bad[:3]}")
                print(f"{how:7s} {kind:11s} {t_file:5.1f}s {t_bag:5.1f}s  "
                      + "  ".join(f"{c:>22s}" for c in cells))
        print()
        verdict = ("all outputs byte-identical" if all_identical else
                   "within 1e-9" if worst_all <= 1e-9 else "ABOVE 1e-9")
        print(f"largest difference of any number: {worst_all:.3g} ({verdict}; 'N last digits': "
              "N CSV cells print one unit apart in their last digit, values within 1e-15 of a "
              "rounding boundary)")
        return 0 if worst_all <= 1e-9 else 1
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
