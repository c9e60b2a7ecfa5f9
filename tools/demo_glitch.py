"""Issue #20 acceptance 3: the demo's sound map with an odometry glitch against the same demo
without it.

Runs `soundmap demo` (the paper-mapping scenario, the MRPT filter in the loop) twice through the
real CLI: as is, and with `--odometry-glitch T` (one bogus increment of 2 m / -60 deg). Prints
both maps' scores, whether the same loudspeakers are matched, the ratio of mean errors (target
<= 1.2), and how long the filter was not `tracking` (poses.csv's health column).

    PYTHONPATH=python python tools/demo_glitch.py [--at 30] [--duration S] [--keep DIR]
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path


def demo(out: Path, extra: list[str], duration: float | None) -> dict:
    cmd = [sys.executable, "-m", "soundmap", "demo", "--out", str(out), *extra]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{run.stderr[-2000:]}")
    metrics = json.loads((out / "metrics.json").read_text())
    with (out / "poses.csv").open() as f:
        rows = list(csv.DictReader(f))
    dt = float(rows[1]["t"]) - float(rows[0]["t"]) if len(rows) > 1 else 0.0
    health = Counter(r["health"] for r in rows)
    loc_line = next((ln for ln in run.stdout.splitlines() if ln.startswith("localization")), "")
    return {"metrics": metrics, "health_s": {k: v * dt for k, v in health.items()},
            "stdout": loc_line}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--at", type=float, default=30.0, help="glitch time, s (default 30)")
    ap.add_argument("--duration", type=float, help="demo duration (default: the scenario's)")
    ap.add_argument("--keep", type=Path, help="keep both run folders under DIR")
    args = ap.parse_args()
    base = args.keep or Path(tempfile.mkdtemp(prefix="soundmap-glitch-"))
    runs = {"clean": demo(base / "clean", [], args.duration),
            f"glitch at {args.at:g} s": demo(base / "glitch", ["--odometry-glitch", str(args.at)],
                                              args.duration)}
    print(f"{'run':>16} {'matched':>8} {'false':>6} {'dup':>4} {'mean mm':>8} {'labels c/w/u':>13} "
          f"{'not tracking s':>15}")
    speakers = {}
    for name, r in runs.items():
        ms = r["metrics"]["map_sources"]
        lab = ms["labels"]
        off = sum(v for k, v in r["health_s"].items() if k != "tracking")
        speakers[name] = sorted(a["speaker"] for a in ms["assignment"])
        print(f"{name:>16} {ms['matched']:>8} {ms['false']:>6} {ms['duplicates']:>4} "
              f"{ms['mean_error_mm']:>8.1f} {lab['correct']:>5}/{lab['wrong']}/{lab['unknown']:<5} "
              f"{off:>15.1f}")
        if r["stdout"]:
            print(f"{'':>16} {r['stdout']}")
    (clean, glitch) = runs.values()
    same = list(speakers.values())[0] == list(speakers.values())[1] and \
        clean["metrics"]["map_sources"]["false"] == glitch["metrics"]["map_sources"]["false"]
    ratio = glitch["metrics"]["map_sources"]["mean_error_mm"] / \
        clean["metrics"]["map_sources"]["mean_error_mm"]
    print(f"same sources: {'yes' if same else 'NO'}; mean error ratio {ratio:.2f} "
          f"(target <= 1.2): {'pass' if same and ratio <= 1.2 else 'FAIL'}")
    if args.keep:
        print(f"run folders: {base}/clean, {base}/glitch")


if __name__ == "__main__":
    main()
