"""``soundmap evaluate``: the paper's Table II metrics for any run folder."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="score a run folder against truth.json (Table II metrics)",
        description="Compute per-speaker mean position error and correct/wrong/unknown\n"
        "recognition rates of a run folder (written by `soundmap run` or `soundmap demo`)\n"
        "against a truth file, print a table like the paper's Table II and write\n"
        "DIR/metrics.json: {mean_distance_error_mm, recognition: {correct, wrong, unknown},\n"
        "map_recognition: {...}, speakers: [{id, label, distance_error_mm, correct, wrong,\n"
        "unknown, mapped, map_correct, map_wrong, map_unknown, ...}...]} (rates 0-1).\n\n"
        "Two recognition readings: `recognition` scores the PCMs label of every detection\n"
        "(observations.csv, joined to the speaker within the bearing gate); `map_recognition`\n"
        "scores the label the map gives every time step's estimate (estimates.csv: positions\n"
        "by their stream's speaker, direction rays by bearing), which is what the paper counts\n"
        "for Table II. Position errors: every position estimate of a speaker's streams.\n\n"
        "map_sources scores the source map (map.json sources, one entry per sound):\n"
        "{matched, missed, false, duplicates, mean_error_mm, positioned, labels: {correct,\n"
        "wrong, unknown}, assignment: [...]}. Rule: a one-to-one assignment (Hungarian, least\n"
        "total normalized error) of map sources to the speakers that played during the run;\n"
        "a position source may match a speaker within --source-gate (0.5 m), a direction-only\n"
        "source one whose bearing from the source's vantage point ('from') is within\n"
        "--bearing-gate (8 deg). An unmatched source within those gates of some speaker is a\n"
        "duplicate, any other unmatched source is false; unmatched speakers are missed.\n"
        "mean_error_mm averages the matched position sources; labels counts the matched\n"
        "sources' labels against their speakers'.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="truth.json: {\"speakers\": [{\"id\": 1, \"label\": \"duck\", \"x\": 2.0, "
        "\"y\": -1.0, \"active\": [[0, 60]]}, ...]} (map frame, metres, seconds)",
    )
    p.add_argument("dir", type=Path, help="run folder (map.json, estimates.csv, ...)")
    p.add_argument("--truth", type=Path, required=True, help="truth.json of the scene")
    p.add_argument("--bearing-gate", type=float, default=8.0,
                   help="deg; a detection (or a direction-only map source) belongs to the "
                   "speaker within this bearing (default 8)")
    p.add_argument("--source-gate", type=float, default=0.5,
                   help="m; a position map source may match a speaker this close (default 0.5)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from soundmap.evaluate import evaluate, load_truth, write_metrics
    from soundmap.results import read_run

    rec = read_run(args.dir)
    m = evaluate(rec, load_truth(args.truth), bearing_gate_deg=args.bearing_gate,
                 source_gate_m=args.source_gate)
    from soundmap.outputs import add_to_manifest

    path = write_metrics(m, args.dir)  # before printing: a closed pipe loses nothing
    add_to_manifest(args.dir, path.name)  # a later --force run may replace it
    print(m.table())
    print(f"wrote {path}")
    return 0
