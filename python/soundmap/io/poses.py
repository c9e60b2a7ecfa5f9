"""Robot poses: CSV with header ``t,x,y,theta`` — seconds from the first audio sample, metres and
radians in the map frame — interpolated to frame times. An optional last column ``health`` holds
the localization health of each pose (HEALTH_STATES; a file without it is all ``tracking``):
frames whose pose is ``lost`` or ``ambiguous`` are not triangulated."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from soundmap.errors import InputError
from soundmap.io.text import iter_text_lines

POSE_HEADER = ["t", "x", "y", "theta"]
# Localization health of a pose (soundmap.robot's particle filter): one compact mode that
# explains the scans; converging or spread; the scans are not explained (recovering); several
# poses explain them equally. Poses that are lost or ambiguous are not trusted.
HEALTH_STATES = ("tracking", "uncertain", "lost", "ambiguous")
UNTRUSTED = ("lost", "ambiguous")


MAX_SPEED = 3.0  # m/s: faster than any indoor robot (issue #12's plausibility bound)
MAX_YAW_RATE = 10.0  # rad/s


@dataclass
class Poses:
    """Timed poses; t strictly increasing (s), x, y (m), theta (rad, map frame)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    health: np.ndarray | None = None  # str per pose (HEALTH_STATES); None: all tracking

    def __post_init__(self) -> None:
        n = len(self.t)
        for name in ("x", "y", "theta"):
            if len(getattr(self, name)) != n:
                raise InputError(f"poses: column {name} has a different length from t")
        if n == 0:
            raise InputError("poses: no rows")
        if self.health is not None:
            self.health = np.asarray(self.health, dtype=object)
            if len(self.health) != n:
                raise InputError("poses: column health has a different length from t")
            bad = sorted({str(h) for h in self.health} - set(HEALTH_STATES))
            if bad:
                raise InputError(f"poses: health {bad[0]!r} is not one of "
                                 f"{', '.join(HEALTH_STATES)}")
        arr = np.stack([self.t, self.x, self.y, self.theta])
        if not np.all(np.isfinite(arr)):
            row = int(np.argwhere(~np.isfinite(arr))[0][1])
            raise InputError(f"poses: row {row + 1} has a NaN or Inf value")
        d = np.diff(self.t)
        if np.any(d <= 0):
            k = int(np.argmax(d <= 0))
            raise InputError(
                f"poses: times must increase strictly; row {k + 2} (t = {self.t[k + 1]}) "
                f"is not after row {k + 1} (t = {self.t[k]}). Sort the file by t."
            )

    def check_plausible(self, duration: float | None = None) -> None:
        """Refuse poses that no robot drives: faster than MAX_SPEED or turning faster than
        MAX_YAW_RATE (times in ms? headings in degrees? a jump?), or (given the recording's
        duration) sampled so sparsely that the times must be in other units."""
        if len(self.t) < 2:
            return
        dt = np.diff(self.t)
        v = np.hypot(np.diff(self.x), np.diff(self.y)) / dt
        w = np.abs(np.diff(np.unwrap(self.theta))) / dt
        if self.health is not None:
            # A localizer that recovers from being lost jumps to the right pose: expected.
            trusted = self.health == "tracking"
            both = trusted[:-1] & trusted[1:]
            v, w = np.where(both, v, 0.0), np.where(both, w, 0.0)
        if v.max() > MAX_SPEED:
            k = int(np.argmax(v))
            raise InputError(
                f"poses: {v[k]:.3g} m/s between t = {self.t[k]:.3f} and {self.t[k + 1]:.3f} s "
                f"(more than {MAX_SPEED:g} m/s): positions in mm, times in ms, or a jump? x, y "
                "are metres, t seconds")
        if w.max() > MAX_YAW_RATE:
            k = int(np.argmax(w))
            raise InputError(
                f"poses: heading turns at {w[k]:.3g} rad/s between t = {self.t[k]:.3f} and "
                f"{self.t[k + 1]:.3f} s (more than {MAX_YAW_RATE:g} rad/s): theta in degrees? "
                "theta is radians")
        if duration is not None and np.median(dt) > max(1.0, duration):
            raise InputError(
                f"poses: one pose every {np.median(dt):.3g} s for a {duration:.3g}-s recording: "
                "times in ms? t counts seconds from the first audio sample")

    def interpolate(self, times: np.ndarray) -> np.ndarray:
        """(len(times), 3) poses at the given times; heading interpolated on the circle.
        Times outside the pose range raise InputError naming the range."""
        times = np.asarray(times, dtype=float)
        if len(times) and (times.min() < self.t[0] - 1e-9 or times.max() > self.t[-1] + 1e-9):
            raise InputError(
                f"poses cover t = {self.t[0]:.3f}..{self.t[-1]:.3f} s but frames need "
                f"t = {times.min():.3f}..{times.max():.3f} s"
            )
        th = np.unwrap(self.theta)
        out = np.stack(
            [np.interp(times, self.t, self.x), np.interp(times, self.t, self.y),
             np.interp(times, self.t, th)],
            axis=1,
        )
        out[:, 2] = np.angle(np.exp(1j * out[:, 2]))
        return out


def read_poses(path: str | Path) -> Poses:
    """A poses CSV (t,x,y,theta[,health]), read row by row into arrays: memory follows the
    number of poses, not the text (a 60-min log at 60 Hz is 216,000 rows)."""
    from array import array

    p = Path(path)
    rows = csv.reader(iter_text_lines(p, "poses file"))
    cols = [array("d") for _ in range(4)]
    health: list[str] | None = None
    header: list[str] | None = None
    col = -1
    try:
        for r in rows:
            if header is None:
                header = [h.strip() for h in r]
                if header[:4] != POSE_HEADER:
                    raise InputError(f"{p}: header must start with {','.join(POSE_HEADER)}, "
                                     f"got {r}")
                if "health" in header[4:]:
                    col, health = header.index("health"), []
                continue
            if not r or not any(c.strip() for c in r):
                continue
            if len(r) < 4:
                raise InputError(f"{p}: every row needs t,x,y,theta (line {rows.line_num} has "
                                 f"{len(r)} values)")
            try:
                for a, c in zip(cols, r[:4], strict=True):
                    a.append(float(c))
            except ValueError as e:
                raise InputError(f"{p}: non-numeric value on line {rows.line_num} ({e})") from e
            if health is not None:
                if len(r) <= col:
                    raise InputError(f"{p}: the health column is empty in some rows (line "
                                     f"{rows.line_num})")
                health.append(r[col].strip())
    except csv.Error as e:
        raise InputError(f"{p}: not a CSV file ({e})") from e
    if header is None:
        raise InputError(f"{p} is empty; expected header {','.join(POSE_HEADER)}")
    if not len(cols[0]):
        raise InputError(f"{p} has a header but no poses")
    t, x, y, th = (np.frombuffer(a, dtype=float).copy() for a in cols)
    try:
        return Poses(t, x, y, th, None if health is None else np.array(health, dtype=object))
    except InputError as e:
        raise InputError(f"{p}: {e}") from e


def write_poses(path: str | Path, poses: Poses) -> None:
    with Path(path).open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(POSE_HEADER + (["health"] if poses.health is not None else []))
        for k, row in enumerate(zip(poses.t, poses.x, poses.y, poses.theta, strict=True)):
            w.writerow([f"{v:.6f}" for v in row]
                       + ([poses.health[k]] if poses.health is not None else []))
