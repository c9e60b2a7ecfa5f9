"""Issue #20 acceptance: the MRPT particle filter on the hard robot scenario family.

Per seed of soundmap.robot.hard_scenes (a 12 x 9 m room the project's other scenes don't use:
people walking through the laser's view, a box moved 0.3 m / 10 deg from the map, a 2-m glass
section, two wheel slips, an odometry glitch of 2 m / -60 deg and a kidnapping of 2-5 m), tracking
from the known start pose. Prints the per-seed table: recovery time after the glitch and the
kidnapping (the error stays below 0.3 m for 5 s), the tracking RMSE and max error outside the 5 s
after every event, the time spent not `tracking`, and the step rate. Then the symmetric room with
global localization: how long `ambiguous` is reported, whether the wrong twin is ever reported
as `tracking`, and a control room without the one asymmetric feature (it must stay ambiguous).

The same filter with recovery off (`--compare`: no particle injection) is run on the same logs as
the peer.

    PYTHONPATH=python python tools/hard_localization.py [--seeds 0-9] [--compare]

Seeds 0-9 are the acceptance seeds; the recovery parameters were chosen on seeds 100-109.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from soundmap.config import LocalizationConfig  # noqa: E402
from soundmap.robot import ParticleFilterLocalizer  # noqa: E402
from soundmap.robot import hard_scenes as hs  # noqa: E402


def seeds_arg(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def track(scene: hs.HardScene, cfg: LocalizationConfig, global_: bool = False):
    loc = ParticleFilterLocalizer(scene.map, cfg)
    if global_:
        loc.init_global()
    else:
        loc.init_pose(scene.data.truth[0])
    est = []
    t0 = time.process_time()
    for k in range(1, len(scene.data.t)):
        est.append(loc.step(scene.data.odometry[k], scene.data.scans[k], float(scene.data.t[k])))
    return est, len(est) / max(time.process_time() - t0, 1e-9)


def fmt_s(v: float) -> str:
    return "never" if math.isinf(v) else f"{v:.1f}"


def hard_table(seeds: list[int], cfg: LocalizationConfig, label: str) -> int:
    print(f"\n== hard family, {label}: recovery <= {hs.RECOVERY_WITHIN_S:g} s (error < "
          f"{hs.RECOVERED_M} m for {hs.RECOVERY_HOLD_S:g} s), RMSE outside {hs.EVENT_WINDOW_S:g} s "
          "after each event")
    print(f"{'seed':>4} {'glitch s':>9} {'kidnap s':>9} {'kidnap':>14} {'RMSE cm':>8} "
          f"{'max cm':>7} {'not tracking s':>15} {'steps/s':>8}  recovered")
    ok = 0
    rmses = []
    for seed in seeds:
        scene = hs.hard_scene(seed, config=cfg)
        est, rate = track(scene, cfg)
        s = hs.score_recovery(scene, est)
        kid = next(e.detail for e in scene.events if e.kind == "kidnap")
        ok += s.recovered
        rmses.append(s.rmse_m)
        print(f"{seed:>4} {fmt_s(s.recovery_s['glitch']):>9} {fmt_s(s.recovery_s['kidnap']):>9} "
              f"{kid:>14} {100 * s.rmse_m:>8.1f} {100 * s.max_error_m:>7.1f} "
              f"{s.not_tracking_s:>15.1f} {rate:>8.0f}  {'yes' if s.recovered else 'NO'}",
              flush=True)
    print(f"recovered in {ok} of {len(seeds)} seeds; RMSE outside the event windows: mean "
          f"{100 * np.mean(rmses):.1f} cm, max {100 * np.max(rmses):.1f} cm")
    return ok


def symmetric_table(seeds: list[int], cfg: LocalizationConfig) -> None:
    print("\n== symmetric room, global localization (twins: 180-deg turn about the centre)")
    print(f"{'seed':>4} {'room':>9} {'ambiguous s':>12} {'first tracking s':>17} "
          f"{'wrong twin as tracking':>23} {'RMSE cm once tracking':>22}")
    for room in ("niche", "no niche"):
        for seed in seeds:
            scene = hs.symmetric_scene(seed, cfg)
            if room == "no niche":  # the control: a room that is exactly symmetric
                cells = scene.map.cells.copy()
                cells[-2:, 54:62] = hs.OCCUPIED
                m = hs.OccupancyMap(cells, scene.map.resolution, scene.map.origin)
                scene = replace(scene, map=m, world=m, data=hs.simulate_sensors(
                    m, scene.data.truth, cfg, seed=seed))
            est, _ = track(scene, cfg, global_=True)
            truth = scene.data.truth[1:]
            err = np.linalg.norm(np.array([e.mean[:2] for e in est]) - truth[:, :2], axis=1)
            health = np.array([e.health for e in est])
            dt = 1.0 / cfg.rate_hz
            tracking = health == "tracking"
            first = float(scene.data.t[1:][tracking][0]) if tracking.any() else math.nan
            wrong = int(np.sum(tracking & (err > 0.3)))
            rmse = float(np.sqrt(np.mean(err[tracking] ** 2))) if tracking.any() else math.nan
            print(f"{seed:>4} {room:>9} {np.sum(health == 'ambiguous') * dt:>12.1f} "
                  f"{'never' if math.isnan(first) else f'{first:.1f}':>17} {wrong:>23} "
                  f"{'-' if math.isnan(rmse) else f'{100 * rmse:.1f}':>22}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0-9", help="hard-family seeds, e.g. 0-9 or 100-109")
    ap.add_argument("--symmetric-seeds", default="0-2", help="symmetric-room seeds")
    ap.add_argument("--compare", action="store_true",
                    help="also run the filter with recovery off on the same logs (the peer)")
    args = ap.parse_args()
    cfg = LocalizationConfig()
    seeds = seeds_arg(args.seeds)
    hard_table(seeds, cfg, "recovery on (soundmap)")
    if args.compare:
        hard_table(seeds, replace(cfg, recovery=False), "recovery off (no particle injection)")
    symmetric_table(seeds_arg(args.symmetric_seeds), cfg)


if __name__ == "__main__":
    main()
