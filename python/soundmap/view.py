"""A rerun recording (.rrd) of a run folder: the run as a story in time (issue #19).

Every entity is stamped on the timeline ``t`` (seconds from the first audio sample, as in the
run's files); positions are in the map frame (metres; 3-D archetypes at z = 0, ``world`` is
right-handed with z up, and the recording's default blueprint shows ``world`` from above with +y
up, as map.png, next to the spectrum: rerun's 2-D views always draw +y downwards, rerun issue
#1387):

* ``world/robot/pose`` (a point and a heading arrow per frame) and ``world/robot/path`` (the
  path so far, every ``PATH_EVERY`` frames);
* ``world/truth/speakers``: the true loudspeakers (when truth is given or the run folder has
  ``sim/truth.json``), coloured when they play;
* ``world/detections``: each frame's detections as bearing rays from the robot, labelled;
* ``world/streams``: each time step's stream estimates (positions as points, direction-only
  ones as rays), labelled with the stream id and its label;
* ``world/map/sources/ID``: each map source from its ``first_seen`` on, at its final estimate:
  a point with its label and probability, the 2-sigma covariance ellipse (``.../ellipse``) or
  the bearing ray of a direction-only source;
* ``spectrum/image``: the DSBF spatial spectrum as a scrolling image (the last
  ``SPECTRUM_ROWS`` frames x azimuth, newest at the bottom), when the run's audio is at hand
  (``sim/audio.wav`` of a demo, or ``--audio``); it is recomputed with the front-end.

Needs the ``view`` extra (rerun-sdk): ``pip install 'soundmap[view]'``.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from soundmap.errors import InputError

TIMELINE = "t"
PATH_EVERY = 8  # frames between path updates (0.26 s)
RAY_M = 6.0  # length of the bearing rays of detections
SOURCE_RAY_M = 8.0  # length of a direction-only source's ray
SPECTRUM_ROWS = 256  # frames of the scrolling spectrum (8 s)
SPECTRUM_EVERY = 8  # frames between spectrum images
APP_ID = "soundmap"


def need_rerun():
    try:
        import rerun as rr
    except ImportError as e:
        raise InputError("soundmap view needs rerun-sdk: install the view extra, pip install "
                         "'soundmap[view]' (tools/setup.sh installs it)") from e
    return rr


def _palette(labels: list[str]) -> dict[str, tuple[int, int, int]]:
    import matplotlib

    cmap = matplotlib.colormaps["tab20"]
    out = {"unknown": (150, 150, 150)}
    for i, lab in enumerate(sorted(set(labels) - {"unknown"})):
        r, g, b, _ = cmap(i % 20)
        out[lab] = (int(255 * r), int(255 * g), int(255 * b))
    return out


def _ellipse(x: float, y: float, cov: Any, sigmas: float = 2.0, n: int = 48) -> np.ndarray:
    c = np.asarray(cov, float).reshape(2, 2)
    w, v = np.linalg.eigh(0.5 * (c + c.T))
    w = np.sqrt(np.maximum(w, 0.0)) * sigmas
    a = np.linspace(0.0, 2 * math.pi, n)
    pts = (v @ np.vstack([w[0] * np.cos(a), w[1] * np.sin(a)])).T
    return pts + [x, y]


def _z0(xy: Any) -> np.ndarray:
    """(n, 2) map-frame points -> (n, 3) at z = 0 (the recording's archetypes are 3-D, see the
    module docstring)."""
    a = np.asarray(xy, float).reshape(-1, 2)
    return np.column_stack([a, np.zeros(len(a))])


def blueprint(rr, xy: Any):
    """The default layout: ``world`` seen from straight above (+x right, +y up), framing the
    points xy (n, 2: the robot's path, the sources), next to the spatial spectrum."""
    import rerun.blueprint as rrb

    a = np.asarray(xy, float).reshape(-1, 2)
    a = a[np.all(np.isfinite(a), axis=1)] if len(a) else np.zeros((1, 2))
    lo, hi = (a.min(axis=0), a.max(axis=0)) if len(a) else (np.zeros(2), np.zeros(2))
    cx, cy = (lo + hi) / 2
    height = 1.2 * max(float(np.max(hi - lo)), 4.0)  # the camera's height above the floor
    top = rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital,
                            position=[cx, cy - 0.02 * height, height],
                            look_target=[cx, cy, 0.0], eye_up=[0.0, 0.0, 1.0])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="map (top view)", eye_controls=top,
                              line_grid=rrb.LineGrid3D(spacing=1.0)),
            rrb.Spatial2DView(origin="/spectrum", name="spatial spectrum (azimuth x time)"),
            column_shares=[3, 2]),
        collapse_panels=True)


def _truth(run_dir: Path, truth: Path | None) -> list[dict] | None:
    p = truth if truth is not None else run_dir / "sim" / "truth.json"
    if not p.is_file():
        if truth is not None:
            raise InputError(f"truth file {truth} does not exist")
        return None
    try:
        return list(json.loads(p.read_text())["speakers"])
    except (ValueError, KeyError, TypeError) as e:
        raise InputError(f"{p}: expected {{\"speakers\": [...]}} ({e})") from e


def _spectra(audio: list[Path], array: str):
    """(times, azimuths, power (frames, dirs)) of the front-end on the audio."""
    from soundmap.config import Config
    from soundmap.frontend import Frontend
    from soundmap.io.arrays import ArrayGeometry
    from soundmap.io.audio import read_audio

    cfg = Config().frontend
    geo = ArrayGeometry.load(array)
    a = read_audio(audio, channels=geo.size, sample_rate=cfg.sample_rate)
    res = Frontend(geo, cfg).process_recording(a.samples)
    if not res:
        return None
    return (np.array([r.t for r in res]), res[0].spectrum.azimuths,
            np.stack([r.spectrum.power for r in res]).astype(np.float32))


def record(run_dir: str | Path, out: str | Path, *, truth: Path | None = None,
           audio: list[Path] | None = None, array: str = "soundmap32",
           spectrum: bool = True) -> dict[str, Any]:
    """Write the .rrd of run_dir to out (a temporary sibling renamed into place); returns a
    summary (entities, time range, number of map sources)."""
    rr = need_rerun()
    from soundmap.results import read_run

    run_dir = Path(run_dir)
    rec = read_run(run_dir)
    speakers = _truth(run_dir, truth)
    sources = list(rec.final_map.get("sources", []))
    labels = [o.label for o in rec.observations] + [s.get("label", "unknown") for s in sources]
    labels += [s["label"] for s in speakers or []]
    colour = _palette(labels)
    out = Path(out)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    stream = rr.RecordingStream(APP_ID, recording_id=f"soundmap-view-{run_dir.name}")
    stream.save(str(tmp))
    entities: set[str] = set()

    def log(path: str, item, *, t: float | None = None, static: bool = False) -> None:
        if t is not None:
            stream.set_time(TIMELINE, duration=float(t))
        stream.log(path, item, static=static)
        entities.add(path)

    try:
        times = np.asarray(rec.frame_times, float)
        poses = np.asarray(rec.frame_poses, float).reshape(-1, 3)
        if not len(times):
            raise InputError(f"{run_dir}: the run has no frames (poses.csv is empty)")
        # Static context: the world's coordinates.
        stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        # Robot path and pose per frame, detections per frame (observations are per frame t).
        obs_by_t: dict[float, list] = {}
        for o in rec.observations:
            obs_by_t.setdefault(round(o.t, 4), []).append(o)
        est_by_t: dict[float, list] = {}
        for e in rec.estimates:
            est_by_t.setdefault(round(e.t, 4), []).append(e)
        active: list[bool] | None = None
        for k, (t, (x, y, th)) in enumerate(zip(times, poses, strict=True)):
            stream.set_time(TIMELINE, duration=float(t))
            path = poses[:k + 1, :2] if k % PATH_EVERY == 0 or k == len(times) - 1 else None
            active = _log_frame(log, rr, colour, float(t), (x, y, th), path,
                                obs_by_t.get(round(float(t), 4), []),
                                est_by_t.get(round(float(t), 4), []), speakers, active)
        _log_sources(log, rr, colour, sources, float(times[0]))
        # The spatial spectrum, when the audio is at hand.
        audio = audio if audio is not None else (
            [run_dir / "sim" / "audio.wav"] if (run_dir / "sim" / "audio.wav").is_file()
            else None)
        n_spectrum = 0
        if spectrum and audio:
            spec = _spectra(list(audio), array)
            if spec is not None:
                st, _az, power = spec
                for k in range(0, len(st), SPECTRUM_EVERY):
                    rows = power[max(0, k + 1 - SPECTRUM_ROWS):k + 1]
                    log("spectrum/image", rr.Image(_spectrum_image(rows)), t=float(st[k]))
                    n_spectrum += 1
        where = [poses[:, :2], *([[s["x"], s["y"]]] for s in [*sources, *(speakers or [])]
                                 if "x" in s and "y" in s)]
        stream.send_blueprint(blueprint(rr, np.concatenate([np.reshape(w, (-1, 2))
                                                            for w in where])))
        stream.flush()
    finally:
        stream.disconnect()
    if not tmp.is_file():
        raise InputError(f"rerun wrote no recording to {tmp}")
    os.replace(tmp, out)
    return {"entities": sorted(entities), "t0": float(times[0]), "t1": float(times[-1]),
            "sources": len(sources), "spectrum_images": n_spectrum}


def _log_frame(log, rr, colour, t: float, pose, path, obs, est, speakers, active):
    """One frame: the robot, its path so far (when given), the detections as bearing rays, the
    streams' estimates, the speakers playing now. Returns which speakers play (for the next)."""
    x, y, th = pose
    log("world/robot/pose", rr.Points3D(_z0([[x, y]]), radii=0.12, colors=[(30, 30, 30)]))
    log("world/robot/heading", rr.Arrows3D(
        origins=_z0([[x, y]]), vectors=_z0([[0.5 * math.cos(th), 0.5 * math.sin(th)]])))
    if path is not None:
        log("world/robot/path", rr.LineStrips3D([_z0(path)], radii=0.02, colors=[(90, 90, 90)]))
    if obs:
        ends = [[x + RAY_M * math.cos(th + math.radians(o.azimuth_deg)),
                 y + RAY_M * math.sin(th + math.radians(o.azimuth_deg))] for o in obs]
        log("world/detections", rr.LineStrips3D(
            [_z0([[x, y], e]) for e in ends], radii=0.01,
            colors=[colour.get(o.label, colour["unknown"]) for o in obs],
            labels=[o.label for o in obs]))
    else:
        log("world/detections", rr.Clear(recursive=False))
    pos = [e for e in est if e.kind == "position"]
    rays = [e for e in est if e.kind != "position"]
    if pos:
        log("world/streams/positions", rr.Points3D(
            _z0([[e.x, e.y] for e in pos]), radii=0.08,
            colors=[colour.get(e.label, colour["unknown"]) for e in pos],
            labels=[f"stream {e.stream_id}: {e.label}" for e in pos]))
    else:
        log("world/streams/positions", rr.Clear(recursive=False))
    if rays:
        log("world/streams/directions", rr.LineStrips3D(
            [_z0([[e.x, e.y], [e.x + SOURCE_RAY_M * math.cos(e.bearing),
                               e.y + SOURCE_RAY_M * math.sin(e.bearing)]]) for e in rays],
            radii=0.015, colors=[colour.get(e.label, colour["unknown"]) for e in rays],
            labels=[f"stream {e.stream_id}: {e.label}" for e in rays]))
    else:
        log("world/streams/directions", rr.Clear(recursive=False))
    if speakers:
        now = [any(a <= t <= b for a, b in s.get("active", [[-math.inf, math.inf]]))
               for s in speakers]
        if now != active:
            log("world/truth/speakers", rr.Points3D(
                _z0([[s["x"], s["y"]] for s in speakers]), radii=0.15,
                colors=[colour.get(s["label"], (0, 0, 0)) if a else (210, 210, 210)
                        for s, a in zip(speakers, now, strict=True)],
                labels=[s["label"] for s in speakers]))
        return now
    return active


def _log_sources(log, rr, colour, sources: list[dict], t0: float) -> None:
    """The map's sources, each from its first_seen on, at its final estimate."""
    for s in sources:
        sid = s.get("id")
        t = float(s.get("first_seen", t0))
        lab = s.get("label", "unknown")
        p = s.get("probabilities", {}).get(lab)
        text = f"{sid}: {lab}" + (f" {100 * p:.0f}%" if isinstance(p, (int, float)) else "")
        col = colour.get(lab, colour["unknown"])
        base = f"world/map/sources/{sid}"
        if s.get("kind") == "position":
            log(base, rr.Points3D(_z0([[s["x"], s["y"]]]), radii=0.14, colors=[col],
                                  labels=[text]), t=t)
            if s.get("covariance") is not None:
                log(f"{base}/ellipse", rr.LineStrips3D(
                    [_z0(_ellipse(s["x"], s["y"], s["covariance"]))], radii=0.02,
                    colors=[col]), t=t)
        else:
            fx, fy = s.get("from", [s.get("x", 0.0), s.get("y", 0.0)])
            b = float(s["bearing"])
            log(base, rr.Points3D(_z0([[fx, fy]]), radii=0.05, colors=[col], labels=[text]),
                t=t)
            log(f"{base}/ray", rr.LineStrips3D(
                [_z0([[fx, fy], [fx + SOURCE_RAY_M * math.cos(b),
                                 fy + SOURCE_RAY_M * math.sin(b)]])], radii=0.03,
                colors=[col]), t=t)


def _spectrum_image(rows: np.ndarray) -> np.ndarray:
    """The last SPECTRUM_ROWS spatial spectra (power, rows x azimuth) as a uint8 image, each
    row in dB below its own peak (20 dB range), newest at the bottom."""
    db = 10 * np.log10(np.maximum(rows, 1e-12))
    db -= db.max(axis=1, keepdims=True)
    img = np.clip(255 * (1 + db / 20.0), 0, 255).astype(np.uint8)
    pad = np.zeros((SPECTRUM_ROWS - len(img), img.shape[1]), np.uint8)
    return np.vstack([pad, img])


class LiveRecording:
    """The .rrd of a run written as its frames come (`soundmap run --view`): Pipeline.on_frame
    feeds ``frame``, ``close`` adds the map's sources and renames the file into place. Entity
    paths as ``record``; memory stays bounded (the path keeps one point every PATH_EVERY frames,
    the spectrum its last SPECTRUM_ROWS rows)."""

    def __init__(self, out: str | Path, labels: list[str], name: str = "run") -> None:
        self.rr = need_rerun()
        self.out = Path(out)
        self.tmp = self.out.with_name(f".{self.out.name}.{os.getpid()}.tmp")
        self.colour = _palette([*labels, "unknown"])
        self.stream = self.rr.RecordingStream(APP_ID, recording_id=f"soundmap-run-{name}")
        self.stream.save(str(self.tmp))
        self.stream.log("world", self.rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.entities: set[str] = set()
        self.frames = 0
        self.t0 = self.t1 = math.nan
        self._path: list[tuple[float, float]] = []
        self._spectra: list[np.ndarray] = []

    def _log(self, path: str, item, *, t: float | None = None, static: bool = False) -> None:
        if t is not None:
            self.stream.set_time(TIMELINE, duration=float(t))
        self.stream.log(path, item, static=static)
        self.entities.add(path)

    def frame(self, out) -> None:  # out: soundmap.pipeline.FrameOutput
        t = float(out.t)
        self.t0 = t if self.frames == 0 else self.t0
        self.t1 = t
        self.stream.set_time(TIMELINE, duration=t)
        path = None
        if self.frames % PATH_EVERY == 0:
            self._path.append((out.pose[0], out.pose[1]))
            path = np.asarray(self._path)
        _log_frame(self._log, self.rr, self.colour, t, out.pose, path, out.observations,
                   out.estimates, None, None)
        if out.spectrum is not None:
            self._spectra = [*self._spectra[-(SPECTRUM_ROWS - 1):], np.asarray(out.spectrum)]
            if self.frames % SPECTRUM_EVERY == 0:
                self._log("spectrum/image", self.rr.Image(_spectrum_image(np.stack(self._spectra))))
        self.frames += 1

    def close(self, final_map: dict | None) -> dict[str, Any]:
        sources = list((final_map or {}).get("sources", []))
        try:
            _log_sources(self._log, self.rr, self.colour, sources,
                         self.t0 if self.frames else 0.0)
            where = [np.reshape(self._path, (-1, 2)), *(np.reshape([s["x"], s["y"]], (1, 2))
                                                        for s in sources
                                                        if "x" in s and "y" in s)]
            self.stream.send_blueprint(blueprint(self.rr, np.concatenate(where)))
            self.stream.flush()
        finally:
            self.stream.disconnect()
        if not self.tmp.is_file():
            raise InputError(f"rerun wrote no recording to {self.tmp}")
        os.replace(self.tmp, self.out)
        return {"entities": sorted(self.entities), "t0": self.t0, "t1": self.t1,
                "sources": len(sources), "frames": self.frames}


def display_available() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_viewer(path: Path) -> bool:
    """Start the rerun viewer on path (detached); False when there is none to start."""
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if not Path(exe).is_file() and shutil.which(exe) is None:
        return False
    subprocess.Popen([exe, str(path)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                     start_new_session=True)
    return True


def read_recording(path: str | Path) -> dict[str, Any]:
    """What an .rrd holds, per entity: rows and the range of the ``t`` timeline (seconds); for
    tests and `soundmap view --check`."""
    rr = need_rerun()
    out: dict[str, dict[str, Any]] = {}
    for c in rr.chunk.RrdReader(str(path)).stream():
        e = out.setdefault(c.entity_path, {"rows": 0, "t": [], "columns": set()})
        e["rows"] += c.num_rows
        rb = c.to_record_batch()
        e["columns"].update(rb.schema.names)
        if TIMELINE in rb.schema.names:
            e["t"] += [v.total_seconds() for v in rb.column(TIMELINE).to_pylist()
                       if v is not None]
    return out
