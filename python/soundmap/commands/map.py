"""``soundmap map``: the labelled sound map from per-frame detections and robot poses."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from soundmap.errors import InputError

DESCRIPTION = """\
Build the labelled sound map (paper IV-C, Table I) from per-frame detections and robot poses:
sound streams by eq. (2)-(3), then RANSAC triangulation of each stream's last 2 s of global
bearings, with a 2x2 covariance per position, or the mean global direction and a reason when
the bearings are nearly parallel.

Inputs
  OBS.csv    header t,azimuth_deg,label[,power] -- one row per detection; t in s (frame centre,
             the same clock as the poses), azimuth in deg in the robot frame (0 = forward,
             counter-clockwise), label from PCMs ('unknown' if not identified). Rows of one
             frame share the same t; rows must be sorted by t.
  POSES.csv  header t,x,y,theta -- array pose in the map frame (m, m, rad), interpolated to the
             detection times (must cover them).

Outputs (in --out DIR)
  timeline.csv     every --every-th frame: t,id,label,kind,x,y,cov_xx,cov_xy,cov_yy,bearing_rad,
                   reason,observations  (kind 'position' or 'direction')
  sources.json     the final map: live sources and the history of ended ones, with label votes,
                   position + covariance (+ 95 % ellipse) or bearing, first/last seen, fused
                   position over disjoint windows
  assignments.csv  each input row's stream id (-1: dropped as a second detection of a sound)
  written only when the whole mapping succeeded. DIR must be new or empty; --force replaces only
  soundmap's own files in it (the ones map writes and the ones listed in
  DIR/.soundmap-output.json) and keeps everything else; the inputs are never written over.
"""

OUTPUTS = ("timeline.csv", "sources.json", "assignments.csv")


def register(sub: argparse._SubParsersAction) -> None:
    from soundmap.outputs import add_output_arguments

    p = sub.add_parser(
        "map", help="sound streams + RANSAC triangulation: the labelled sound map",
        description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("observations", metavar="OBS.csv", help="detections (see above)")
    p.add_argument("--poses", required=True, metavar="POSES.csv", help="robot poses t,x,y,theta")
    add_output_arguments(p)
    p.add_argument("--config", help="TOML/YAML/JSON overriding [tracking] / [triangulation]")
    p.add_argument("--every", type=int, default=1, help="write every N-th frame to timeline.csv")
    p.set_defaults(func=run)


def read_observations(path: Path) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    from soundmap.io.text import read_text

    try:
        return _read_observations(path, read_text(path, "detections file"))
    except csv.Error as e:
        raise InputError(f"{path}: not a CSV file ({e})") from e


def _read_observations(path: Path, text: str
                       ) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    import io

    with io.StringIO(text, newline="") as fh:
        reader = csv.DictReader(fh)
        need = {"t", "azimuth_deg", "label"}
        if reader.fieldnames is None or not need <= set(reader.fieldnames):
            raise InputError(
                f"{path}: header must hold t,azimuth_deg,label[,power]; got {reader.fieldnames}"
            )
        t, az, lab, pw = [], [], [], []
        for row_no, row in enumerate(reader, start=2):
            if None in row.values() or None in row:  # a short or a long row
                raise InputError(f"{path}: row {row_no} does not have one value per column of "
                                 f"the header ({','.join(reader.fieldnames)})")
            try:
                t.append(float(row["t"]))
                az.append(float(row["azimuth_deg"]))
                pw.append(float(row["power"]) if row.get("power") not in (None, "") else 1.0)
            except ValueError as e:
                raise InputError(f"{path}: row {row_no}: {e}") from e
            lab.append(row["label"] or "unknown")
    t_arr = np.array(t)
    if len(t_arr) and np.any(np.diff(t_arr) < 0):
        k = int(np.argmax(np.diff(t_arr) < 0))
        raise InputError(f"{path}: rows must be sorted by t; row {k + 3} is before row {k + 2}")
    if not np.all(np.isfinite(t_arr)) or not np.all(np.isfinite(az)):
        raise InputError(f"{path}: a t or azimuth_deg value is NaN or Inf")
    if len(az) and np.max(np.abs(az)) > 360.0:
        raise InputError(f"{path}: azimuth_deg {np.max(np.abs(az)):.6g} is not an angle in "
                         "degrees (-360..360)")
    return t_arr, np.array(az), lab, np.array(pw)


def run(args: argparse.Namespace) -> int:
    from soundmap.outputs import OutputFolder

    if args.every < 1:
        raise InputError("--every must be >= 1")
    folder = OutputFolder(args.out, force=args.force,
                          inputs=[args.observations, args.poses, args.config],
                          will_write=OUTPUTS, command="soundmap map")
    with folder as tmp:
        summary = _map(args, tmp)
    print(f"{summary}; wrote {args.out}/timeline.csv, sources.json, assignments.csv")
    return 0


def _map(args: argparse.Namespace, out: Path) -> str:
    """The mapping proper, writing into ``out``; returns what it found, for the summary line."""
    from soundmap.config import Config
    from soundmap.io.poses import read_poses
    from soundmap.mapping import CHI2_2_95, MappedSource, SoundMapper
    from soundmap.progress import progress

    cfg = Config.load(args.config) if args.config else Config()
    t_obs, az, labels, power = read_observations(Path(args.observations))
    if len(t_obs) == 0:
        raise InputError(f"{args.observations}: no detections")
    times, frame = np.unique(t_obs, return_inverse=True)
    poses = read_poses(args.poses).interpolate(times)

    mapper = SoundMapper(cfg.tracking, cfg.triangulation)
    starts = np.searchsorted(frame, np.arange(len(times) + 1))
    ids = np.full(len(t_obs), -1)
    with (out / "timeline.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "id", "label", "kind", "x", "y", "cov_xx", "cov_xy", "cov_yy",
                    "bearing_rad", "reason", "observations"])
        for f in progress(range(len(times)), desc="mapping"):
            sl = slice(starts[f], starts[f + 1])
            got = mapper.run(times[f:f + 1], poses[f:f + 1], np.zeros(sl.stop - sl.start, int),
                             az[sl], labels[sl], power[sl])
            ids[sl] = got
            if f % args.every:
                continue
            for s in mapper.snapshot().sources:
                c = s.covariance
                w.writerow([f"{times[f]:.4f}", s.id, s.label, s.kind,
                            "" if s.x is None else f"{s.x:.4f}",
                            "" if s.y is None else f"{s.y:.4f}",
                            *(["", "", ""] if c is None else
                              [f"{c[0, 0]:.6g}", f"{c[0, 1]:.6g}", f"{c[1, 1]:.6g}"]),
                            "" if s.bearing is None else f"{s.bearing:.5f}", s.reason,
                            s.observations])
    resolved = [mapper.resolve(int(i)) if i >= 0 else -1 for i in ids]
    with (out / "assignments.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["row", "t", "azimuth_deg", "label", "stream"])
        for k, (t, a, lab, sid) in enumerate(zip(t_obs, az, labels, resolved, strict=True)):
            w.writerow([k, f"{t:.4f}", f"{a:.3f}", lab, sid])

    def as_json(s: MappedSource) -> dict:
        d = {"id": s.id, "label": s.label, "votes": s.votes, "kind": s.kind,
             "first_seen": s.first_seen, "last_seen": s.last_seen, "reason": s.reason,
             "observations": s.observations, "bearing_rad": s.bearing, "origin": s.origin}
        if s.kind == "position":
            ell = s.ellipse(0.95)
            d.update(x=s.x, y=s.y, covariance=np.asarray(s.covariance).tolist(),
                     ellipse95={"semi_major": ell[0], "semi_minor": ell[1], "angle_rad": ell[2]})
        if s.fused_x is not None:
            d.update(fused_x=s.fused_x, fused_y=s.fused_y,
                     fused_covariance=np.asarray(s.fused_covariance).tolist())
        return d

    snap = mapper.snapshot()
    (out / "sources.json").write_text(json.dumps(
        {"t": snap.t, "chi2_95": CHI2_2_95, "live": [as_json(s) for s in snap.sources],
         "history": [as_json(s) for s in snap.history], "merges": mapper.merges}, indent=1))
    n_pos = sum(s.kind == "position" for s in snap.sources)
    return (f"{len(t_obs)} detections in {len(times)} frames -> {len(snap.sources)} live sources "
            f"({n_pos} with a position), {len(snap.history)} ended")
