"""Issue #19 acceptance 1: a 20-job sweep (paper-mapping demo, 5 seeds x 4 values of one
tracking parameter, 20 s each) with `soundmap batch --executor local` and with `--executor dask`
(a LocalCluster of 2 workers); checks that both give the same results.csv (every column but
`seconds`, the jobs' wall time) and the same map.json / metrics.json per job, and prints the
wall time of each.

    nice .venv/bin/python tools/batch_sweep.py [--out /tmp/batch_sweep] [--seeds 5]
        [--duration 20] [--workers 2]
"""

from __future__ import annotations

import argparse
import csv
import filecmp
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

VALUES = (5.0, 10.0, 15.0, 25.0)  # tracking.max_join_deg (default 15)


def manifest(seeds: int, duration: float) -> str:
    return (f'[[job]]\nkind = "demo"\nname = "mapping"\nscenario = "paper-mapping"\n'
            f'seed = {list(range(seeds))}\nduration = {duration}\n\n'
            f'[sweep]\n"tracking.max_join_deg" = {list(VALUES)}\n')


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        out = list(csv.DictReader(f))
    for r in out:
        r.pop("seconds")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/batch_sweep"))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    shutil.rmtree(a.out, ignore_errors=True)
    a.out.mkdir(parents=True)
    m = a.out / "sweep.toml"
    m.write_text(manifest(a.seeds, a.duration))
    # A private, empty simulator cache: the first batch renders every scene (two workers may
    # render the same one at once), the second reads them all from the cache.
    env = {**os.environ, "SOUNDMAP_SIM_CACHE": str(a.out / "sim-cache")}
    exe = Path(sys.executable).with_name("soundmap")
    wall = {}
    for kind in ("local", "dask"):
        t0 = time.perf_counter()
        subprocess.run([str(exe), "batch", str(m), "--out", str(a.out / kind), "--executor",
                        kind, "--workers", str(a.workers)], check=True, env=env)
        wall[kind] = time.perf_counter() - t0
    local, dask = rows(a.out / "local" / "results.csv"), rows(a.out / "dask" / "results.csv")
    same_rows = local == dask
    diff_files = []
    for r in local:
        for f in ("map.json", "metrics.json", "estimates.csv", "observations.csv", "poses.csv"):
            p, q = (a.out / k / "jobs" / r["job"] / f for k in ("local", "dask"))
            if not (p.is_file() and q.is_file() and filecmp.cmp(p, q, shallow=False)):
                diff_files.append(f"{r['job']}/{f}")
    ok = sum(r["status"] == "ok" for r in local)
    print(f"\n{len(local)} jobs ({ok} ok): results.csv local vs dask "
          f"{'IDENTICAL' if same_rows else 'DIFFERENT'} (all columns but seconds); per-job "
          f"map.json/metrics.json/estimates.csv/observations.csv/poses.csv: "
          f"{'all identical' if not diff_files else 'differ: ' + ', '.join(diff_files)}")
    print(f"wall: local pool {wall['local']:.0f} s, dask LocalCluster {wall['dask']:.0f} s "
          f"({a.workers} workers each)")
    return 0 if same_rows and not diff_files and ok == len(local) else 1


if __name__ == "__main__":
    sys.exit(main())
