"""Degraded arrays on the demo recording (issue #12 acceptance 5): dead, noisy, delayed and
clipped microphones, with the channel-health monitor (soundmap.health) on and off, against the
clean run. The chain is `soundmap demo`'s (paper-mapping, 60 s, MRPT poses); the health gates
were chosen on other scenes (config.HealthConfig), not on this one: --scenario runs the same
table on another scene (e.g. intermittent-150, where the delay gate was chosen), --cases on some
of the cases, --monitor-only without the runs with the monitor off.

    .venv/bin/python tools/degraded_arrays.py [--channels 0,8,16,24] [--duration 60]
        [--scenario paper-mapping] [--cases clean,delayed] [--monitor-only]
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing as mp

import numpy as np

CASES = ("clean", "4 dead", "4 noisy (+20 dB)", "4 delayed 1 sample", "4 delayed 2 samples",
         "clipped at 10 % of peak")


def degrade(audio: np.ndarray, case: str, bad: list[int], seed: int = 0) -> np.ndarray:
    x = audio.copy()
    rng = np.random.default_rng(seed)
    if case == "4 dead":
        x[bad] = 0.0
    elif case.startswith("4 noisy"):
        for c in bad:  # white noise 20 dB above the channel's own level
            rms = float(np.sqrt(np.mean(audio[c] ** 2)))
            x[c] += rng.normal(0.0, 10.0 * rms, audio.shape[1]).astype(np.float32)
    elif case.startswith("4 delayed"):
        d = int(case.split()[2])
        for c in bad:
            x[c, d:], x[c, :d] = audio[c, :-d], 0.0
    elif case.startswith("clipped"):
        peak = 0.1 * float(np.max(np.abs(audio)))
        x = np.clip(audio, -peak, peak)
    return x


def _run(job):
    from soundmap.config import Config
    from soundmap.evaluate import evaluate, load_truth
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.pipeline import Pipeline
    from soundmap.runner import load_models, localize_simulated
    from soundmap.sim import Scenario

    case, health, audio, poses, truth_path, bad, scenario = job
    cfg = Config()
    cfg.health = dataclasses.replace(cfg.health, enabled=health)
    scn = Scenario.load(scenario)
    provider, _ = localize_simulated(scn, poses, cfg)
    pipe = Pipeline(ArrayGeometry.load(scn.array), load_models(None, cfg), provider, cfg)
    rec = pipe.run(degrade(audio, case, bad))
    m = evaluate(rec, load_truth(truth_path)).map_sources
    named = sorted({e["channel"] for e in rec.health if e["event"] != "restored"})
    kinds = sorted({e["event"] for e in rec.health if e["event"] != "restored"})
    speakers = len(load_truth(truth_path))
    delays = [e["value"] for e in rec.health if e["event"] == "delayed"]  # when first named
    return (case, health, m["matched"], m["mean_error_mm"], m["false"], named, kinds, speakers,
            delays)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--channels", default="0,8,16,24", help="the degraded mics (default "
                    "0,8,16,24)")
    ap.add_argument("--duration", type=float, default=None,
                    help="seconds of the scene (default: paper-mapping 60, others their own)")
    ap.add_argument("--scenario", default="paper-mapping")
    ap.add_argument("--cases", default="", help="comma-separated words: only the cases whose "
                    "name holds one of them (the clean run is always made)")
    ap.add_argument("--monitor-only", action="store_true",
                    help="only the runs with the health monitor on")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    bad = [int(c) for c in args.channels.split(",")]

    import tempfile
    from pathlib import Path

    from soundmap.progress import progress_bar
    from soundmap.sim import Scenario, render

    work = Path(tempfile.mkdtemp(prefix="soundmap-degraded-"))
    duration = args.duration or (60.0 if args.scenario == "paper-mapping" else None)
    sim = render(Scenario.load(args.scenario), out_dir=work / "scene",
                 duration=duration, show_progress=False)
    truth = sim.out_dir / "truth.json"
    words = [w for w in args.cases.split(",") if w]
    cases = [c for c in CASES if c == "clean" or not words or any(w in c for w in words)]
    jobs = [(c, h, sim.audio, sim.poses, truth, bad, args.scenario) for c in cases
            for h in (True, False) if h or (c != "clean" and not args.monitor_only)]
    rows = {}
    with progress_bar(total=len(jobs), desc="cases", unit="run") as bar, \
            mp.get_context("fork").Pool(args.workers) as pool:
        for r in pool.imap(_run, jobs):
            rows[(r[0], r[1])] = r
            bar.update(1)
    clean = rows[("clean", True)]
    seconds = sim.audio.shape[1] / sim.sample_rate
    what = "demo recording (paper-mapping" if args.scenario == "paper-mapping" else \
        f"scene ({args.scenario}"
    print(f"\n{what}, {seconds:.0f} s), degraded mics {bad}")
    print(f"{'case':26s} {'health':7s} {'mapped':>7s} {'error mm':>9s} {'x clean':>8s} "
          f"{'false':>6s}  named by the health monitor")
    for case in CASES:
        for h in (True, False):
            if (case, h) not in rows:
                continue
            _, _, matched, err, false, named, kinds, speakers, delays = rows[(case, h)]
            ratio = err / clean[3] if err and clean[3] else float("nan")
            names = f"{','.join(kinds)}: {named}" if named else "-"
            spread = f" (delays {min(delays):+.2f}..{max(delays):+.2f} samples)" if delays else ""
            print(f"{case:26s} {'on' if h else 'off':7s} {matched:5d}/{speakers:<3d}"
                  f"{err or 0:9.0f} {ratio:8.2f} {false:6d}  {names}{spread}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
