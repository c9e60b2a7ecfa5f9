"""The bad-input table (issue #12 acceptance 2): every input file of `soundmap run` (and of
`evaluate`, `map` and `localize`) broken in every way a hostile new user manages, each case run
through the CLI in this process. A case passes when the command
- refuses it with exit code 1 and ONE line on stderr (the project's error, naming what to fix), or
- accepts it (exit 0) when the input is fine after all (CRLF line ends, a UTF-8 BOM, ...), or
  warns about it when the case is marked "warn";
and fails on a traceback (any exception out of the CLI), an exit 0 on an input that must be
refused, or a multi-line error.

    .venv/bin/python tools/bad_inputs.py [--only KIND] [--list]

tests/python/test_bad_inputs.py runs the whole table.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import sys
import tempfile
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SECONDS = 0.5  # the recording's length: accepted cases run the whole chain on it, quickly


@dataclass
class Case:
    kind: str  # which input is broken
    name: str
    expect: str  # "error" | "ok" | "warn"
    # makes the case in a fresh copy of the base folder; returns the CLI arguments
    make: Callable[[Path], list[str]]


@dataclass
class Result:
    case: Case
    code: int | None
    stderr: str
    traceback: str | None

    @property
    def ok(self) -> bool:
        if self.traceback is not None:
            return False
        lines = [line for line in self.stderr.splitlines() if line.strip()
                 and "warning" not in line and not line.startswith(("audition chain", "\r"))]
        if self.case.expect == "error":
            return self.code == 1 and len([x for x in lines if "error" in x]) == 1
        if self.case.expect == "warn":
            return self.code == 0 and "warning" in self.stderr
        return self.code == 0

    def verdict(self) -> str:
        if self.traceback is not None:
            return "TRACEBACK"
        if self.case.expect == "error" and self.code == 0:
            return "EXIT 0 (garbage)"
        return "ok" if self.ok else f"exit {self.code}"


# ---- the base inputs ---------------------------------------------------------------------------

def make_base(folder: Path) -> None:
    """A valid run: 0.5 s of a 32-mic recording of one source, poses, truth, a sensor log."""
    from soundmap.io import ArrayGeometry, write_audio

    geo = ArrayGeometry.load("soundmap32")
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "array.json").write_text(json.dumps({"name": "a32", "mics": geo.mics.tolist()}))
    n = int(SECONDS * 16000)
    rng = np.random.default_rng(0)
    s = rng.normal(0, 0.05, n)
    spec, f = np.fft.rfft(s), np.fft.rfftfreq(n, 1 / 16000)
    tau = -(geo.mics @ np.array([1.0, 0.0, 0.0])) / 343.0
    x = np.fft.irfft(spec[None] * np.exp(-2j * np.pi * f[None] * tau[:, None]), n)
    x += rng.normal(0, 0.002, x.shape)
    write_audio(folder / "rec.wav", x.astype(np.float32), 16000)
    t = np.linspace(0.0, SECONDS, 11)
    (folder / "poses.csv").write_text("t,x,y,theta\n" + "".join(
        f"{v:.4f},{0.1 * v:.4f},0.0,0.0\n" for v in t))
    (folder / "truth.json").write_text(json.dumps({"speakers": [
        {"id": 1, "label": "dog", "x": 3.0, "y": 0.0, "active": [[0.0, SECONDS]]}]}))
    (folder / "odom.csv").write_text("t,dx,dy,dtheta\n" + "".join(
        f"{v:.4f},0.01,0.0,0.0\n" for v in np.arange(0.0, SECONDS + 0.05, 0.1)))
    ts = np.arange(0.0, SECONDS + 0.05, 0.1)
    np.savez(folder / "scans.npz", t=ts, ranges=np.full((len(ts), 181), 3.0))
    (folder / "config.toml").write_text("[tracking]\nwindow = 2.0\n")
    # a small occupancy map (ROS map_server): 12 x 8 m free room with walls, 0.1 m cells
    img = np.full((80, 120), 254, np.uint8)
    img[0, :] = img[-1, :] = img[:, 0] = img[:, -1] = 0
    (folder / "room.pgm").write_bytes(b"P5\n120 80\n255\n" + img.tobytes())
    (folder / "room.yaml").write_text(MAP_YAML)
    (folder / "scene.toml").write_text(SCENE)
    # a run folder for `evaluate`, and a detections CSV for `map`
    from soundmap.cli import main

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        if main(run_args(folder, **{"--out": str(folder / "runout")})) != 0:
            raise SystemExit("the base run failed")
    (folder / "obs.csv").write_text("t,azimuth_deg,label\n" + "".join(
        f"{0.032 * k + 0.032:.3f},{10 + 0.1 * k:.2f},dog\n" for k in range(12)))


SCENE = """name = "bad-inputs"
seed = 0
duration = 0.5

[room]
size = [8.0, 6.0, 3.0]
origin = [-4.0, -3.0, 0.0]
rt20 = 0.15

[array]
name = "soundmap32"
height = 0.8

[noise]
snr_db = 15.0

[[speakers]]
id = 1
position = [2.0, 1.0, 1.0]
label = "dog"
active = [[0.0, 0.5]]

[trajectory]
kind = "polyline"
speed = 0.4
waypoints = [[-2.0, 0.0], [2.0, 0.0]]
"""

MAP_YAML = ("image: room.pgm\nresolution: 0.1\norigin: [-6.0, -4.0, 0.0]\nnegate: 0\n"
            "occupied_thresh: 0.65\nfree_thresh: 0.196\n")


def run_args(d: Path, **over: str | None) -> list[str]:
    args = {"--audio": str(d / "rec.wav"), "--array": str(d / "array.json"),
            "--poses": str(d / "poses.csv"), "--out": str(d / "out")}
    args.update({k: v for k, v in over.items()})
    out = ["run"]
    for k, v in args.items():
        if v is not None:
            out += [k, v]
    return out


# ---- corruptions of a text file ----------------------------------------------------------------

def text_breakers(good: str) -> dict[str, tuple[str, Callable[[Path], None]]]:
    """name -> (expect, change(path)) for a text input whose valid content is `good`."""
    def w(data: bytes) -> Callable[[Path], None]:
        return lambda p: p.write_bytes(data)
    g = good.encode()
    lines = good.splitlines()
    return {
        "empty file": ("error", w(b"")),
        "whitespace only": ("error", w(b"  \n\n \t\n")),
        "random binary": ("error", w(bytes(np.random.default_rng(1).integers(0, 256, 400,
                                                                                dtype=np.uint8)))),
        "non-UTF-8 byte": ("error", w(g[:len(g) // 2] + b"\xff\xfe" + g[len(g) // 2:])),
        "truncated in the middle": ("error", w(g[:max(len(g) // 3, 1)])),
        "NUL bytes": ("error", w(b"\x00" * 64)),
        "a directory": ("error", lambda p: (p.unlink(), p.mkdir())),
        "missing": ("error", lambda p: p.unlink()),
        "CRLF line ends": ("ok", w(good.replace("\n", "\r\n").encode())),
        "UTF-8 BOM": ("ok", w(b"\xef\xbb\xbf" + g)),
        "header only": ("error", w((lines[0] + "\n").encode())) if len(lines) > 1 else
        ("error", w(b"")),
    }


def csv_breakers(header: str, row: Callable[[int], list[str]], rows: int
                 ) -> dict[str, tuple[str, Callable[[Path], None]]]:
    """Corruptions specific to a numeric CSV with `header` and row(i) cells."""
    def body(f: Callable[[int, list[str]], list[str] | None], head: str = header) -> str:
        out = [head]
        for i in range(rows):
            r = f(i, row(i))
            if r is not None:
                out.append(",".join(r))
        return "\n".join(out) + "\n"

    def w(text: str) -> Callable[[Path], None]:
        return lambda p: p.write_text(text)
    cols = header.split(",")
    mid = rows // 2
    cases = {
        "wrong header": ("error", w(body(lambda i, r: r, head=",".join(c.upper()
                                                                         for c in cols)))),
        "no header": ("error", w(body(lambda i, r: r).split("\n", 1)[1])),
        "a column missing": ("error", w(body(lambda i, r: r[:-1], head=",".join(cols[:-1])))),
        "a short row": ("error", w(body(lambda i, r: r[:-1] if i == mid else r))),
        "a text cell": ("error", w(body(lambda i, r: [r[0], "abc", *r[2:]] if i == mid
                                         else r))),
        "an empty cell": ("error", w(body(lambda i, r: [r[0], "", *r[2:]] if i == mid
                                           else r))),
        "NaN": ("error", w(body(lambda i, r: [r[0], "nan", *r[2:]] if i == mid else r))),
        "inf": ("error", w(body(lambda i, r: [r[0], "inf", *r[2:]] if i == mid else r))),
        "1e308": ("error", w(body(lambda i, r: [r[0], "1e308", *r[2:]] if i == mid else r))),
        "NaN time": ("error", w(body(lambda i, r: ["nan", *r[1:]] if i == mid else r))),
        "times not sorted": ("error", w(body(lambda i, r: row(rows - 1 - i) if i in (1, 2)
                                              else r))),
        "a time twice": ("error", w(body(lambda i, r: row(i - 1) if i == mid else r))),
        "times in ms": ("error", w(body(lambda i, r: [f"{float(r[0]) * 1000:g}", *r[1:]]))),
        "negative times": ("error", w(body(lambda i, r: [f"{float(r[0]) - 100:g}", *r[1:]]))),
        "one row": ("error", w(body(lambda i, r: r if i == 0 else None))),
        "extra column": ("ok", w(body(lambda i, r: [*r, "7"], head=header + ",extra"))),
        "spaces around cells": ("ok", w(body(lambda i, r: [f" {c} " for c in r]))),
        "semicolons": ("error", w(body(lambda i, r: r).replace(",", ";"))),
    }
    return cases


def json_breakers(good: dict, required: list[str]) -> dict[str, tuple[str,
                                                                      Callable[[Path], None]]]:
    def w(obj) -> Callable[[Path], None]:
        return lambda p: p.write_text(json.dumps(obj))
    cases = {
        "a JSON list": ("error", w([good])),
        "a JSON string": ("error", w("hello")),
        "JSON null": ("error", w(None)),
        "trailing comma": ("error", lambda p: p.write_text(json.dumps(good)[:-1] + ",}")),
        "single quotes": ("error", lambda p: p.write_text(json.dumps(good).replace('"', "'"))),
    }
    for key in required:
        cases[f"no '{key}'"] = ("error", w({k: v for k, v in good.items() if k != key}))
        cases[f"'{key}' null"] = ("error", w({**good, key: None}))
        cases[f"'{key}' a string"] = ("error", w({**good, key: "x"}))
        cases[f"'{key}' a number"] = ("error", w({**good, key: 3}))
        cases[f"'{key}' empty list"] = ("error", w({**good, key: []}))
    return cases


def all_cases() -> list[Case]:
    cases: list[Case] = []

    def add(kind: str, file: str, breakers: dict, args: Callable[[Path], list[str]]) -> None:
        for name, (expect, change) in breakers.items():
            def make(d: Path, change=change, file=file, args=args) -> list[str]:
                change(d / file)
                return args(d)
            cases.append(Case(kind, name, expect, make))

    # poses.csv
    good_poses = "t,x,y,theta\n" + "".join(f"{v:.4f},{0.1 * v:.4f},0.0,0.0\n"
                                           for v in np.linspace(0.0, SECONDS, 11))
    def pose_row(i):
        return ([f"{SECONDS * i / 10:.4f}", f"{0.01 * i:.4f}", "0.0", "0.0"])
    add("poses", "poses.csv", text_breakers(good_poses), run_args)
    add("poses", "poses.csv", csv_breakers("t,x,y,theta", pose_row, 11), run_args)
    add("poses", "poses.csv", {
        "ends before the audio": ("error", lambda p: p.write_text(
            "t,x,y,theta\n0,0,0,0\n0.2,0,0,0\n")),
        "starts after the audio": ("error", lambda p: p.write_text(
            "t,x,y,theta\n0.3,0,0,0\n0.6,0,0,0\n")),
        "a 500-m jump": ("error", lambda p: p.write_text(
            good_poses.replace(f"{SECONDS / 2:.4f},{0.1 * SECONDS / 2:.4f}",
                               f"{SECONDS / 2:.4f},500"))),
        "headings in degrees": ("error", lambda p: p.write_text("t,x,y,theta\n" + "".join(
            f"{v:.4f},0,0,{90 * v / SECONDS:.3f}\n" for v in np.linspace(0, SECONDS, 11)))),
    }, run_args)
    # odometry + scans + map (the particle-filter route)
    def filt(d: Path) -> list[str]:
        return run_args(d, **{"--poses": None, "--odometry": str(d / "odom.csv"),
                              "--scans": str(d / "scans.npz"), "--map": "paper_room",
                              "--start": "0,0,0"})
    odo_rows = np.arange(0.0, SECONDS + 0.05, 0.1)
    def odo_row(i):
        return ([f"{odo_rows[i]:.4f}", "0.01", "0.0", "0.0"])
    good_odo = "t,dx,dy,dtheta\n" + "".join(",".join(odo_row(i)) + "\n"
                                            for i in range(len(odo_rows)))
    add("odometry", "odom.csv", text_breakers(good_odo), filt)
    add("odometry", "odom.csv", {k: v for k, v in csv_breakers(
        "t,dx,dy,dtheta", odo_row, len(odo_rows)).items()
        if k not in ("extra column",)}, filt)

    def npz(**arrays) -> Callable[[Path], None]:
        return lambda p: np.savez(str(p), **arrays)  # p ends in .npz: written as it is
    ts = np.arange(0.0, SECONDS + 0.05, 0.1)
    add("scans", "scans.npz", {
        "empty file": ("error", lambda p: p.write_bytes(b"")),
        "not a zip": ("error", lambda p: p.write_bytes(b"PK\x03\x04garbage" * 10)),
        "truncated zip": ("error", lambda p: p.write_bytes(p.read_bytes()[:200])),
        "no t": ("error", npz(ranges=np.full((len(ts), 181), 3.0))),
        "no ranges": ("error", npz(t=ts)),
        "ranges 1-D": ("error", npz(t=ts, ranges=np.full(len(ts), 3.0))),
        "fewer scans than odometry": ("error", npz(t=ts[:-1],
                                                  ranges=np.full((len(ts) - 1, 181), 3.0))),
        "other times": ("error", npz(t=ts + 0.05, ranges=np.full((len(ts), 181), 3.0))),
        "90 rays": ("error", npz(t=ts, ranges=np.full((len(ts), 90), 3.0))),
        "negative ranges": ("error", npz(t=ts, ranges=np.full((len(ts), 181), -1.0))),
        "all NaN ranges": ("ok", npz(t=ts, ranges=np.full((len(ts), 181), np.nan))),
        "text ranges": ("error", npz(t=ts, ranges=np.full((len(ts), 181), "a"))),
        "a pickle inside": ("error", npz(t=ts, ranges=np.array([{"a": 1}], dtype=object))),
    }, filt)
    # array.json
    from soundmap.io import ArrayGeometry
    mics = ArrayGeometry.load("soundmap32").mics.tolist()
    good_array = {"name": "a32", "mics": mics}
    add("array", "array.json", text_breakers(json.dumps(good_array)), run_args)
    add("array", "array.json", json_breakers(good_array, ["mics"]), run_args)
    add("array", "array.json", {
        "mics in mm": ("error", lambda p: p.write_text(json.dumps(
            {"name": "a", "mics": (np.asarray(mics) * 1000).tolist()}))),
        "16 mics": ("error", lambda p: p.write_text(json.dumps({"name": "a", "mics": mics[:16]}))),
        "2-D mics": ("error", lambda p: p.write_text(json.dumps(
            {"name": "a", "mics": [m[:2] for m in mics]}))),
        "a NaN mic": ("error", lambda p: p.write_text(json.dumps(
            {"name": "a", "mics": [[float("nan"), 0, 0], *mics[1:]]}).replace("NaN", "NaN"))),
        "two mics at one place": ("error", lambda p: p.write_text(json.dumps(
            {"name": "a", "mics": [mics[1], *mics[1:]]}))),
        "string coordinates": ("error", lambda p: p.write_text(json.dumps(
            {"name": "a", "mics": [["0", "0", "0"], *mics[1:]]}))),
        "a mic with 4 numbers": ("error", lambda p: p.write_text(json.dumps(
            {"name": "a", "mics": [[0, 0, 0, 0], *mics[1:]]}))),
        "no name": ("ok", lambda p: p.write_text(json.dumps({"mics": mics}))),
    }, run_args)
    # the recording
    def wav(samples: np.ndarray, rate: int = 16000, subtype: str = "FLOAT"
            ) -> Callable[[Path], None]:
        import soundfile as sf
        return lambda p: sf.write(str(p), samples.T, rate, subtype=subtype, format="WAV")
    n = int(SECONDS * 16000)
    rng = np.random.default_rng(2)
    base = rng.normal(0, 0.05, (32, n)).astype(np.float32)
    add("audio", "rec.wav", {
        "empty file": ("error", lambda p: p.write_bytes(b"")),
        "random bytes": ("error", lambda p: p.write_bytes(bytes(range(256)) * 8)),
        "a text file": ("error", lambda p: p.write_text("t,x,y\n1,2,3\n")),
        "truncated": ("error", lambda p: p.write_bytes(p.read_bytes()[:len(p.read_bytes()) // 2])),
        "header only": ("error", lambda p: p.write_bytes(p.read_bytes()[:44])),
        "16 channels": ("error", wav(base[:16])),
        "1 channel": ("error", wav(base[:1])),
        "44.1 kHz": ("error", wav(base, 44100)),
        "8 kHz": ("error", wav(base, 8000)),
        "NaN samples": ("error", lambda p: wav(np.where(np.arange(n) == n // 2, np.nan,
                                                        base).astype(np.float32))(p)),
        "inf samples": ("error", lambda p: wav(np.where(np.arange(n) == 10, np.inf,
                                                        base).astype(np.float32))(p)),
        "all zeros": ("error", wav(np.zeros_like(base))),
        "shorter than a frame": ("error", wav(base[:, :500])),
        "one sample": ("error", wav(base[:, :1])),
        "clipped": ("warn", wav(np.clip(base * 40, -1, 1))),
        "in integer units": ("warn", wav(base * 32767)),
        "-100 dBFS": ("warn", wav(base * 1e-5)),
        "16-bit PCM": ("ok", wav(np.clip(base, -1, 1), subtype="PCM_16")),
        "24-bit PCM": ("ok", wav(np.clip(base, -1, 1), subtype="PCM_24")),
        "a directory": ("error", lambda p: (p.unlink(), p.mkdir())),
        "missing": ("error", lambda p: p.unlink()),
    }, run_args)
    # truth.json (run --truth, and evaluate)
    good_truth = {"speakers": [{"id": 1, "label": "dog", "x": 3.0, "y": 0.0,
                                "active": [[0.0, SECONDS]]}]}
    def with_truth(d: Path) -> list[str]:
        return [*run_args(d), "--truth", str(d / "truth.json")]
    add("truth", "truth.json", text_breakers(json.dumps(good_truth)), with_truth)
    add("truth", "truth.json", json_breakers(good_truth, ["speakers"]), with_truth)
    add("truth", "truth.json", {
        "a speaker without x": ("error", lambda p: p.write_text(json.dumps(
            {"speakers": [{"id": 1, "label": "dog", "y": 0.0}]}))),
        "x a string": ("error", lambda p: p.write_text(json.dumps(
            {"speakers": [{"id": 1, "label": "dog", "x": "a", "y": 0.0}]}))),
        "x NaN": ("error", lambda p: p.write_text(
            '{"speakers": [{"id": 1, "label": "dog", "x": NaN, "y": 0.0}]}')),
        "active reversed": ("error", lambda p: p.write_text(json.dumps(
            {"speakers": [{"id": 1, "label": "dog", "x": 3.0, "y": 0.0,
                           "active": [[0.4, 0.1]]}]}))),
        "two speakers, one id": ("error", lambda p: p.write_text(json.dumps(
            {"speakers": [{"id": 1, "label": "dog", "x": 3.0, "y": 0.0},
                          {"id": 1, "label": "duck", "x": 1.0, "y": 0.0}]}))),
    }, with_truth)
    # --config
    for suffix, good_cfg in ((".toml", "[tracking]\nwindow = 2.0\n"),
                             (".yaml", "tracking:\n  window: 2.0\n"),
                             (".json", '{"tracking": {"window": 2.0}}')):
        def cfg_args(d: Path, suffix=suffix) -> list[str]:
            return [*run_args(d), "--config", str(d / f"config{suffix}")]

        def setup(text: str | bytes, suffix=suffix) -> Callable[[Path], None]:
            def f(p: Path) -> None:
                q = p.with_name(f"config{suffix}")
                (q.write_bytes if isinstance(text, bytes) else q.write_text)(text)
            return f
        cases_cfg = {f"{suffix}: {k}": ("error", setup(v)) for k, v in {
            "syntax error": "[tracking\nwindow = " if suffix == ".toml" else
            ("tracking: [\n  window: 2" if suffix == ".yaml" else '{"tracking": '),
            "unknown section": ("[trackng]\nwindow = 2.0\n" if suffix == ".toml" else
                                ("trackng:\n  window: 2.0\n" if suffix == ".yaml" else
                                 '{"trackng": {"window": 2.0}}')),
            "unknown key": ("[tracking]\nwindoww = 2.0\n" if suffix == ".toml" else
                            ("tracking:\n  windoww: 2.0\n" if suffix == ".yaml" else
                             '{"tracking": {"windoww": 2.0}}')),
            "wrong type": ("[tracking]\nwindow = \"two\"\n" if suffix == ".toml" else
                           ("tracking:\n  window: two\n" if suffix == ".yaml" else
                            '{"tracking": {"window": "two"}}')),
            "window 0": ("[tracking]\nwindow = 0.0\n" if suffix == ".toml" else
                         ("tracking:\n  window: 0.0\n" if suffix == ".yaml" else
                          '{"tracking": {"window": 0.0}}')),
            "a list at the top": ("x = 1\n" if suffix == ".toml" else
                                  ("- 1\n- 2\n" if suffix == ".yaml" else "[1, 2]")),
            "non-UTF-8": b"\xff\xfe" + good_cfg.encode(),
            "pcms training key": ("[pcms]\nbands = 24\n" if suffix == ".toml" else
                                  ("pcms:\n  bands: 24\n" if suffix == ".yaml" else
                                   '{"pcms": {"bands": 24}}')),
            "section not a table": ("tracking = 3\n" if suffix == ".toml" else
                                    ("tracking: 3\n" if suffix == ".yaml" else
                                     '{"tracking": 3}')),
        }.items()}
        cases_cfg[f"{suffix}: empty file"] = ("ok" if suffix != ".json" else "error",
                                              setup(""))
        cases_cfg[f"{suffix}: valid"] = ("ok", setup(good_cfg))
        add("config", "config.toml", cases_cfg, cfg_args)
    # --models
    def models_args(d: Path) -> list[str]:
        return [*run_args(d), "--models", str(d / "m.pcms")]
    add("models", "m.pcms", {
        "missing": ("error", lambda p: None),
        "empty file": ("error", lambda p: p.write_bytes(b"")),
        "a text file": ("error", lambda p: p.write_text("models\n")),
        "a zip of nothing": ("error", lambda p: np.savez(str(p), a=np.zeros(1)) or
                             Path(str(p) + ".npz").replace(p)),
        "a directory": ("error", lambda p: p.mkdir()),
    }, models_args)
    # the occupancy map of the particle-filter route (ROS map_server YAML + PGM)
    def filt_map(d: Path) -> list[str]:
        a = filt(d)
        return [*a[:a.index("--map") + 1], str(d / "room.yaml"),
                *a[a.index("--map") + 2:]]
    add("map", "room.yaml", text_breakers(MAP_YAML), filt_map)

    def yaml_with(**kv: str) -> Callable[[Path], None]:
        def f(p: Path) -> None:
            lines = dict(line.split(": ", 1) for line in MAP_YAML.strip().splitlines())
            for k, v in kv.items():
                if v is None:
                    lines.pop(k, None)
                else:
                    lines[k] = v
            p.write_text("".join(f"{k}: {v}\n" for k, v in lines.items()))
        return f
    add("map", "room.yaml", {
        "no image": ("error", yaml_with(image=None)),
        "image missing": ("error", yaml_with(image="nothere.pgm")),
        "no resolution": ("error", yaml_with(resolution=None)),
        "resolution 0": ("error", yaml_with(resolution="0")),
        "resolution negative": ("error", yaml_with(resolution="-0.1")),
        "resolution text": ("error", yaml_with(resolution="fine")),
        "resolution .nan": ("error", yaml_with(resolution=".nan")),
        "origin of 2": ("error", yaml_with(origin="[0.0, 0.0]")),
        "origin text": ("error", yaml_with(origin="here")),
        "thresholds swapped": ("error", yaml_with(occupied_thresh="0.1", free_thresh="0.9")),
        "a YAML list": ("error", lambda p: p.write_text("- image: room.pgm\n")),
        "YAML syntax error": ("error", lambda p: p.write_text("image: [room.pgm\n")),
        "resolution 1e-6 (huge grid)": ("error", yaml_with(resolution="0.000001")),
    }, filt_map)
    pgm_ok = b"P5\n120 80\n255\n"
    add("map", "room.pgm", {
        "empty image": ("error", lambda p: p.write_bytes(b"")),
        "garbage image": ("error", lambda p: p.write_bytes(b"\x00\x01garbage" * 50)),
        "truncated image": ("error", lambda p: p.write_bytes(p.read_bytes()[:2000])),
        "a PNG header only": ("error", lambda p: p.write_bytes(b"\x89PNG\r\n\x1a\n")),
        "no free cell": ("error", lambda p: p.write_bytes(pgm_ok + bytes(120 * 80))),
        "a text file": ("error", lambda p: p.write_text("P2 not really\n")),
        "16-bit PGM": ("ok", lambda p: p.write_bytes(
            b"P5\n120 80\n65535\n" + np.where(
                np.pad(np.ones((78, 118), bool), 1), 65000, 0).astype(">u2").tobytes())),
    }, filt_map)
    # `soundmap evaluate RUN_DIR --truth`: the run folder's files
    def ev(d: Path) -> list[str]:
        return ["evaluate", str(d / "runout"), "--truth", str(d / "truth.json")]
    for name in ("map.json", "estimates.csv", "observations.csv", "poses.csv"):
        add("evaluate", f"runout/{name}", {f"{name}: {k}": v for k, v in text_breakers(
            "x\n").items() if k not in ("CRLF line ends", "UTF-8 BOM", "header only")}, ev)
    add("evaluate", "runout/estimates.csv", {
        "estimates.csv: wrong header": ("error", lambda p: p.write_text("a,b\n1,2\n")),
        "estimates.csv: a text t": ("error", lambda p: p.write_text(
            "t,stream_id,label,kind,x,y,bearing,source_id\nabc,1,dog,position,1,2,,0\n")),
        "estimates.csv: a short row": ("error", lambda p: p.write_text(
            "t,stream_id,label,kind,x,y,bearing,source_id\n0.1,1,dog\n")),
        "estimates.csv: unknown kind": ("error", lambda p: p.write_text(
            "t,stream_id,label,kind,x,y,bearing,source_id\n0.1,1,dog,blob,1,2,,0\n")),
        "estimates.csv: NaN x": ("error", lambda p: p.write_text(
            "t,stream_id,label,kind,x,y,bearing,source_id\n0.1,1,dog,position,nan,2,,0\n")),
    }, ev)
    add("evaluate", "runout/map.json", {
        "map.json: a list": ("error", lambda p: p.write_text("[]")),
        "map.json: sources a string": ("error", lambda p: p.write_text(
            '{"sources": "x", "history": [], "streams": []}')),
        "map.json: a source without kind": ("error", lambda p: p.write_text(
            '{"sources": [{"id": 1}], "history": [], "streams": []}')),
    }, ev)
    for flag_name, make_ev in (
            ("evaluate: no such folder", lambda d: ["evaluate", str(d / "nothere"), "--truth",
                                                     str(d / "truth.json")]),
            ("evaluate: a file as folder", lambda d: ["evaluate", str(d / "poses.csv"),
                                                       "--truth", str(d / "truth.json")]),
            ("evaluate: valid", ev)):
        cases.append(Case("evaluate", flag_name, "ok" if flag_name.endswith("valid")
                          else "error", make_ev))
    # `soundmap map OBS.csv --poses P`: the detections CSV
    def map_args(d: Path) -> list[str]:
        return ["map", str(d / "obs.csv"), "--poses", str(d / "poses.csv"), "--out",
                str(d / "mapout")]
    obs_good = (d0 := "t,azimuth_deg,label\n") + "".join(
        f"{0.032 * k + 0.032:.3f},{10 + 0.1 * k:.2f},dog\n" for k in range(12))
    del d0
    add("detections", "obs.csv", text_breakers(obs_good), map_args)

    def obs_row(i: int) -> list[str]:
        return [f"{0.032 * i + 0.032:.3f}", f"{10 + 0.1 * i:.2f}", "dog"]
    add("detections", "obs.csv", {k: v for k, v in csv_breakers(
        "t,azimuth_deg,label", obs_row, 12).items() if k not in (
        "a time twice", "1e308", "one row", "times in ms", "negative times")}, map_args)
    add("detections", "obs.csv", {
        "azimuth 1e6": ("error", lambda p: p.write_text(
            "t,azimuth_deg,label\n0.1,1000000,dog\n0.2,10,dog\n")),
        "times past the poses": ("error", lambda p: p.write_text(
            "t,azimuth_deg,label\n0.1,10,dog\n9.0,10,dog\n")),
    }, map_args)
    # `soundmap localize --audio`: the same recording checks outside `run`
    def loc_args(d: Path) -> list[str]:
        return ["localize", "--audio", str(d / "rec.wav"), "--array", str(d / "array.json"),
                "--csv", str(d / "loc.csv")]
    for name, (expect, change) in {
            "empty file": ("error", lambda p: p.write_bytes(b"")),
            "16 channels": ("error", wav(base[:16])),
            "NaN samples": ("error", lambda p: wav(np.where(np.arange(n) == n // 2, np.nan,
                                                            base).astype(np.float32))(p)),
            "truncated": ("error", lambda p: p.write_bytes(p.read_bytes()[:1000])),
            "shorter than a frame": ("error", wav(base[:, :500])),
            "random bytes": ("error", lambda p: p.write_bytes(bytes(range(256)) * 8)),
            "valid": ("ok", lambda p: None)}.items():
        def make_loc(d: Path, change=change) -> list[str]:
            change(d / "rec.wav")
            return loc_args(d)
        cases.append(Case("localize", f"audio: {name}", expect, make_loc))
    # `soundmap map --poses`: the same poses breakers through another command
    add("map poses", "poses.csv", text_breakers(good_poses), map_args)
    add("map poses", "poses.csv", {k: v for k, v in csv_breakers(
        "t,x,y,theta", pose_row, 11).items() if k not in ("times in ms", "negative times")},
        map_args)
    # `soundmap robot plan --map`: the occupancy map through the planner
    def plan_args(d: Path) -> list[str]:
        return ["robot", "plan", "--map", str(d / "room.yaml"), "--start", "-4,0,0",
                "--goal", "4,0", "--out", str(d / "planout")]
    add("robot map", "room.yaml", {k: v for k, v in text_breakers(MAP_YAML).items()}, plan_args)
    add("robot map", "room.yaml", {
        "no image": ("error", yaml_with(image=None)),
        "resolution 0": ("error", yaml_with(resolution="0")),
        "resolution text": ("error", yaml_with(resolution="fine")),
        "origin of 2": ("error", yaml_with(origin="[0.0, 0.0]")),
        "thresholds swapped": ("error", yaml_with(occupied_thresh="0.1", free_thresh="0.9")),
        "YAML syntax error": ("error", lambda p: p.write_text("image: [room.pgm\n")),
    }, plan_args)
    add("robot map", "room.pgm", {
        "garbage image": ("error", lambda p: p.write_bytes(b"\x00\x01garbage" * 50)),
        "truncated image": ("error", lambda p: p.write_bytes(p.read_bytes()[:2000])),
        "no free cell": ("error", lambda p: p.write_bytes(pgm_ok + bytes(120 * 80))),
    }, plan_args)
    for name, expect, argv in [
            ("start in a wall", "error", ["--start", "-6,0,0"]),
            ("start outside the map", "error", ["--start", "-60,0,0"]),
            ("goal outside the map", "error", ["--goal", "40,0"]),
            ("start x,y only", "error", ["--start", "1,2"]),
            ("goal words", "error", ["--goal", "a,b"]),
            ("start NaN", "error", ["--start", "nan,0,0"]),
            ("valid plan", "ok", [])]:
        def make_plan(d: Path, argv=argv) -> list[str]:
            a = plan_args(d)
            for i in range(0, len(argv), 2):
                a[a.index(argv[i]) + 1] = argv[i + 1]
            return a
        cases.append(Case("robot plan", name, expect, make_plan))
    # `soundmap pcms identify MODELS FILE`
    def ident(d: Path, models: str = "default") -> list[str]:
        return ["pcms", "identify", models, str(d / "rec.wav")]
    for name, (expect, change) in {
            "empty file": ("error", lambda p: p.write_bytes(b"")),
            "random bytes": ("error", lambda p: p.write_bytes(bytes(range(256)) * 8)),
            "NaN samples": ("error", lambda p: wav(np.where(np.arange(n) == n // 2, np.nan,
                                                            base).astype(np.float32))(p)),
            "truncated": ("error", lambda p: p.write_bytes(p.read_bytes()[:1000])),
            "a directory": ("error", lambda p: (p.unlink(), p.mkdir())),
            "valid": ("ok", lambda p: None)}.items():
        def make_ident(d: Path, change=change) -> list[str]:
            change(d / "rec.wav")
            return ident(d)
        cases.append(Case("pcms identify", f"audio: {name}", expect, make_ident))
    for name, (expect, change) in {
            "models missing": ("error", lambda p: None),
            "models empty": ("error", lambda p: p.write_bytes(b"")),
            "models text": ("error", lambda p: p.write_text("models\n")),
            "models a zip of nothing": ("error", lambda p: np.savez(str(p), a=np.zeros(1)) or
                                        Path(str(p) + ".npz").replace(p))}.items():
        def make_im(d: Path, change=change) -> list[str]:
            change(d / "m.pcms")
            return ident(d, str(d / "m.pcms"))
        cases.append(Case("pcms identify", name, expect, make_im))
    # `soundmap bag info BAG` on things that are not bags
    def bag_case(make_bag: Callable[[Path], Path]) -> Callable[[Path], list[str]]:
        return lambda d: ["bag", "info", str(make_bag(d))]
    for name, make_bag in [
            ("an empty .bag", lambda d: (d / "x.bag").write_bytes(b"") or d / "x.bag"),
            ("random bytes .bag", lambda d: (d / "x.bag").write_bytes(bytes(range(256)) * 4)
             or d / "x.bag"),
            ("a text .mcap", lambda d: (d / "x.mcap").write_text("hello\n") or d / "x.mcap"),
            ("an empty folder", lambda d: (d / "bagdir").mkdir() or d / "bagdir"),
            ("missing", lambda d: d / "nothere.bag"),
            ("a WAV file", lambda d: d / "rec.wav")]:
        cases.append(Case("bag", name, "error", bag_case(make_bag)))
    # `soundmap sim render SCENARIO.toml`: the scenario file
    def sim_args(d: Path) -> list[str]:
        return ["sim", "render", str(d / "scene.toml"), "--out", str(d / "simout"),
                "--no-cache"]

    def scene_with(old: str, new: str) -> Callable[[Path], None]:
        return lambda p: p.write_text(SCENE.replace(old, new))
    add("scenario", "scene.toml", {k: v for k, v in text_breakers(SCENE).items()
                                   if k != "header only"}, sim_args)
    add("scenario", "scene.toml", {
        "TOML syntax error": ("error", scene_with("[room]", "[room")),
        "unknown key": ("error", scene_with("rt20 = 0.15", "rt20 = 0.15\nrt21 = 1")),
        "size of 2": ("error", scene_with("size = [8.0, 6.0, 3.0]", "size = [8.0, 6.0]")),
        "negative size": ("error", scene_with("size = [8.0, 6.0, 3.0]",
                                              "size = [-8.0, 6.0, 3.0]")),
        "rt20 0": ("error", scene_with("rt20 = 0.15", "rt20 = 0.0")),
        "rt20 text": ("error", scene_with("rt20 = 0.15", "rt20 = \"long\"")),
        "speaker outside the room": ("error", scene_with("position = [2.0, 1.0, 1.0]",
                                                         "position = [20.0, 1.0, 1.0]")),
        "unknown sound class": ("error", scene_with('label = "dog"', 'label = "dragon"')),
        "missing sound file": ("error", scene_with('label = "dog"', 'sound = "nothere.wav"')),
        "duration 0": ("error", scene_with("duration = 0.5", "duration = 0.0")),
        "duration negative": ("error", scene_with("duration = 0.5", "duration = -3.0")),
        "duration NaN": ("error", scene_with("duration = 0.5", "duration = nan")),
        "no speakers": ("error", lambda p: p.write_text(SCENE.split("[[speakers]]")[0] +
                                                       SCENE.split("[trajectory]")[1].join(
                                                           ["[trajectory]", ""]))),
        "unknown trajectory kind": ("error", scene_with('kind = "polyline"', 'kind = "fly"')),
        "one waypoint": ("error", scene_with("waypoints = [[-2.0, 0.0], [2.0, 0.0]]",
                                             "waypoints = [[-2.0, 0.0]]")),
        "waypoint outside the room": ("error", scene_with(
            "waypoints = [[-2.0, 0.0], [2.0, 0.0]]", "waypoints = [[-2.0, 0.0], [30.0, 0.0]]")),
        "speed 0": ("error", scene_with("speed = 0.4", "speed = 0.0")),
        "snr text": ("error", scene_with("snr_db = 15.0", "snr_db = \"loud\"")),
        "unknown array": ("error", scene_with('name = "soundmap32"', 'name = "soundmap99"')),
        "active reversed": ("error", scene_with("active = [[0.0, 0.5]]", "active = [[0.5, 0.1]]")),
        "valid": ("ok", lambda p: None),
    }, sim_args)
    # flags
    def flags(*extra: str, drop: tuple[str, ...] = ()) -> Callable[[Path], list[str]]:
        def f(d: Path) -> list[str]:
            a = run_args(d, **{k: None for k in drop})
            return [*a, *extra]
        return f
    for name, expect, make in [
        ("no --audio", "error", flags(drop=("--audio",))),
        ("no --poses", "error", flags(drop=("--poses",))),
        ("--poses and --odometry", "error", lambda d: [*run_args(d), "--odometry",
                                                        str(d / "odom.csv")]),
        ("--odometry without --map", "error", lambda d: run_args(
            d, **{"--poses": None, "--odometry": str(d / "odom.csv"),
                  "--scans": str(d / "scans.npz")})),
        ("--start x,y", "error", lambda d: [*filt(d)[:-2], "--start", "1,2"]),
        ("--start words", "error", lambda d: [*filt(d)[:-2], "--start", "a,b,c"]),
        ("--out is a file", "error", lambda d: run_args(d, **{"--out": str(d / "poses.csv")})),
        ("--out under a file", "error", lambda d: run_args(
            d, **{"--out": str(d / "poses.csv" / "x")})),
        ("--out is the input folder", "error", lambda d: run_args(d, **{"--out": str(d)})),
        ("unknown array name", "error", lambda d: run_args(d, **{"--array": "soundmap99"})),
        ("--map missing", "error", lambda d: [*filt(d)[:-4], "--map",
                                              str(d / "nomap.yaml"), "--start", "0,0,0"]),
        ("--strict without --bag", "error", flags("--strict")),
        ("valid run", "ok", flags()),
        ("valid run with truth", "ok", lambda d: [*run_args(d), "--truth",
                                                  str(d / "truth.json")]),
        ("valid filter run", "ok", filt),
    ]:
        cases.append(Case("flags", name, expect, make))
    return cases


def run_case(case: Case, base: Path, work: Path) -> Result:
    from soundmap.cli import main

    d = work / "case"
    if d.exists():
        shutil.rmtree(d)
    shutil.copytree(base, d)
    argv = case.make(d)
    err, out = io.StringIO(), io.StringIO()
    tb = None
    code: int | None = None
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as e:  # argparse's usage errors exit 2 with their message
            code = int(e.code or 0)
        except BaseException:  # noqa: BLE001 - a traceback is what the table looks for
            tb = traceback.format_exc()
    return Result(case, code, err.getvalue(), tb)


def run_table(cases: list[Case]) -> list[Result]:
    work = Path(tempfile.mkdtemp(prefix="soundmap-bad-inputs-"))
    try:
        base = work / "base"
        make_base(base)
        return [run_case(c, base, work) for c in cases]
    finally:
        shutil.rmtree(work, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", help="run only the cases of this input kind")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    ap.add_argument("--verbose", action="store_true", help="print every case's message")
    args = ap.parse_args()
    cases = [c for c in all_cases() if not args.only or c.kind == args.only]
    if args.list:
        for c in cases:
            print(f"{c.kind:9s} {c.expect:6s} {c.name}")
        print(f"{len(cases)} cases")
        return 0
    results = run_table(cases)
    bad = [r for r in results if not r.ok]
    for r in results:
        if args.verbose or not r.ok:
            msg = (r.traceback or r.stderr).strip().splitlines()
            print(f"{r.verdict():18s} {r.case.kind:9s} {r.case.name:32s} "
                  f"{msg[-1][:120] if msg else ''}")
    kinds = sorted({r.case.kind for r in results})
    print(f"\n{len(results)} cases over {len(kinds)} input kinds ({', '.join(kinds)}): "
          f"{len(results) - len(bad)} as expected, "
          f"{sum(r.traceback is not None for r in results)} tracebacks, "
          f"{sum(r.case.expect == 'error' and r.code == 0 for r in results)} exit-0 garbage, "
          f"{len(bad)} not as expected")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
