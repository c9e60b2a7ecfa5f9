"""Causal rendering: the audio of a robot whose motion is decided while it drives (issue #18).

``CausalRenderer(scenario, max_duration)`` renders the scene segment by segment: each call
``advance(times, poses)`` gives the true poses of the next driven segment [t, t1] (starting at
the pose where the previous one ended) and returns the M-channel audio of [t, t1). Nothing after
t1 is needed or used, so a controller can decide the next segment from this audio.

It is the renderer of ``soundmap.sim.render`` cut into pieces with its state carried over:
- reverberation: RIRs at key poses with the hat crossfade (``render.convolve_moving``); a key
  is forced at every segment end, so a segment's samples depend only on keys inside it, and each
  block reads the loudspeakers' last RIR-length of history: the tail of what was played before
  the segment is there;
- the direct sound: ``render.direct_paths`` on a window that starts the longest propagation
  delay before the segment (the grid of its 200-Hz pose samples stays aligned to t = 0);
- noise: diffuse and sensor noise drawn per 1-s block of the global timeline (seeded by the
  block index), scaled once from the clean power of the first non-silent segment (the batch
  renderer scales by the whole render's power, which would look into the future) and no peak
  normalization (the batch renderer's output gain is also a whole-render quantity).

The loudspeakers' signals are the world's playback (``render.source_signals`` for the whole
``max_duration``), so changing what a loudspeaker plays after t leaves every sample before t
unchanged. With noise off, a segmented render of a fixed path equals the batch render of the
same path to float rounding (4e-5 relative) when the segment ends fall on the batch renderer's
own key times (the loop's 1-s segments do at 0.4 m/s); a segment end between them moves the
crossfade keys, which changes the audio by ~10 % relative (the discretization of a 0.1 m key
step itself, not a causality effect; tests/python/test_explore.py).
"""

from __future__ import annotations

import math

import numpy as np

from soundmap.errors import InputError
from soundmap.io import ArrayGeometry, Poses
from soundmap.sim import acoustics as ac
from soundmap.sim import trajectory as tj
from soundmap.sim.render import (
    active_intervals,
    convolve_moving,
    direct_paths,
    mic_positions,
    reverb_model,
    sound_files,
    source_signals,
)
from soundmap.sim.scenario import SAMPLE_RATE, Scenario

NOISE_BLOCK_S = 1.0  # s, one seeded draw of diffuse and sensor noise per block
_GRID_HZ = 200  # direct_paths' pose grid


class CausalRenderer:
    """Segment-by-segment rendering of ``scenario`` (module docstring). ``max_duration`` bounds
    the loudspeakers' playback (their signals are made once, as the batch renderer does)."""

    def __init__(self, scenario: Scenario, max_duration: float) -> None:
        if not max_duration > 0:
            raise InputError(f"render duration must be > 0, got {max_duration}")
        scn = scenario.with_duration(max_duration)
        self.scenario = scn
        self.fs = fs = SAMPLE_RATE
        self.n_max = int(round(max_duration * fs))
        self.geo = ArrayGeometry.load(scn.array)
        self.model = reverb_model(scn, fs)
        r = scn.room
        src = np.array([s.position - r.origin for s in scn.speakers])
        self.acou = ac.ShoeboxAcoustics(r.size, src, self.model, fs, scn.seed,
                                        highpass=r.highpass)
        self.tails = self.acou.tails(self.geo.mics)
        self.files = sound_files(scn)
        self.signals = source_signals(scn, self.files, self.n_max, fs)
        self.separate = scn.direct == "interpolated"
        self.points = self.acou.near_images(scn.interpolate_within) if self.separate else []
        # longest direct-path delay (+ the fractional-delay filter and resampling margin)
        diag = float(np.linalg.norm(r.size))
        step = fs // _GRID_HZ
        self._direct_margin = (int(math.ceil((diag + 1.0) * fs / ac.C_SOUND)) + ac.FDL + 64
                               + step)
        mix = ac.diffuse_mixing(self.geo.mics, 512, fs)
        f = np.arange(257) * fs / 512
        self._mix = mix
        self._shape = 1.0 / np.sqrt(np.maximum(f, 50.0)) if scn.noise_color == "pink" else None
        self._noise_gain: tuple[float, float] | None = None
        self._noise_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        # executed true trajectory so far
        self._t: list[np.ndarray] = []
        self._p: list[np.ndarray] = []
        self.n = 0  # samples rendered
        self._key_pose: np.ndarray | None = None  # pose of the key at sample self.n
        self._key_rir: np.ndarray | None = None
        self.keys = 0
        self.render_seconds = 0.0

    @property
    def t(self) -> float:
        """Seconds rendered so far."""
        return self.n / self.fs

    def trajectory(self) -> tj.Trajectory:
        t = np.concatenate(self._t)
        p = np.concatenate(self._p)
        return tj.Trajectory(t, p[:, 0], p[:, 1], p[:, 2])

    def poses(self, rate_hz: float = 50.0) -> Poses:
        """The executed true poses so far, resampled (poses.csv)."""
        return self.trajectory().resampled(rate_hz, self.t)

    def _rir(self, pose: np.ndarray) -> np.ndarray:
        if self._key_pose is not None and np.allclose(pose, self._key_pose, atol=1e-9):
            return self._key_rir  # type: ignore[return-value]
        mics = mic_positions(self.geo, pose[None, :], self.scenario.array_height)[0]
        h = self.acou.ism_rirs(mics - self.scenario.room.origin, direct=not self.separate,
                               exclude_within=self.scenario.interpolate_within) + self.tails
        self.keys += 1
        return h

    def advance(self, times: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """Render [times[0], times[-1]) given the true poses (N, 3) of that segment (times[0]
        must be where the previous segment ended, its pose the same); returns (M, n) float32."""
        import time

        t_wall = time.perf_counter()
        times = np.asarray(times, float)
        poses = np.asarray(poses, float)
        fs, scn = self.fs, self.scenario
        if len(times) < 2 or poses.shape != (len(times), 3) or np.any(np.diff(times) <= 0):
            raise InputError("a segment needs >= 2 strictly increasing times and (N, 3) poses")
        if abs(times[0] - self.t) > 0.5 / fs:
            raise InputError(f"segment starts at {times[0]:.4f} s but {self.t:.4f} s are rendered")
        n0, n1 = self.n, int(round(times[-1] * fs))
        if n1 > self.n_max:
            raise InputError(f"segment ends at {times[-1]:.2f} s, past the render's "
                             f"{self.n_max / fs:.2f} s")
        if n1 <= n0:
            raise InputError("segment shorter than one sample")
        if self._t:
            prev = self._p[-1][-1]
            if not np.allclose(prev[:2], poses[0, :2], atol=1e-6):
                raise InputError("a segment must start at the pose where the previous one ended")
            self._t.append(times[1:])
            self._p.append(poses[1:])
        else:
            self._t.append(times)
            self._p.append(poses)
        seg = tj.Trajectory(times, poses[:, 0], poses[:, 1], poses[:, 2])
        check = seg.at(np.linspace(times[0], times[-1], max(2, int(20 * (times[-1] - times[0])))))
        self._check_inside(check)
        # key poses of this segment: the batch rule, plus a forced key at its end
        rate = 200.0
        tk = np.arange(times[0], times[-1], 1.0 / rate)
        mics = mic_positions(self.geo, seg.at(tk), scn.array_height)
        last_mics = mics[0]
        keys_t = [times[0]]
        last_t = times[0]
        for i in range(1, len(tk)):
            disp = float(np.max(np.linalg.norm(mics[i] - last_mics, axis=-1)))
            if disp >= scn.pose_step_m or tk[i] - last_t >= scn.pose_step_s - 1e-9:
                keys_t.append(tk[i])
                last_mics, last_t = mics[i], tk[i]
        key_n = np.unique(np.concatenate([np.round(np.array(keys_t) * fs).astype(np.int64),
                                          [n1]]))
        key_n = key_n[(key_n >= n0) & (key_n <= n1)]
        if key_n[0] != n0:
            key_n = np.concatenate([[n0], key_n])
        key_pose = seg.at(key_n / fs)
        rirs: dict[int, np.ndarray] = {}

        def rir_at(k: int) -> np.ndarray:
            if k not in rirs:
                if k == 0 and self._key_rir is not None:
                    rirs[k] = self._key_rir
                else:
                    rirs[k] = self._rir(key_pose[k])
                self._key_pose, self._key_rir = key_pose[k].copy(), rirs[k]
            return rirs[k]

        length = self.acou.length
        w0 = max(0, n0 - (length - 1))
        clean = convolve_moving(self.signals[:, w0:n1], key_n - w0, rir_at, length, n1 - w0,
                                self.geo.size, show=False, step=int(scn.pose_step_s * fs),
                                start=n0 - w0)
        # the key at n1 starts the next segment
        last = len(key_n) - 1
        rir_at(last)
        if self.separate:
            step = fs // _GRID_HZ
            d0 = max(0, (n0 - self._direct_margin) // step * step)
            full = self.trajectory()
            local = tj.Trajectory(full.t - d0 / fs, full.x, full.y, full.theta)
            direct = direct_paths(self.signals[:, d0:n1], local, self.geo, scn.array_height,
                                  self.points, scn.room.origin, n1 - d0, fs)
            clean += direct[:, n0 - d0:]
        audio = clean + self._noise(n0, n1, clean)
        self.n = n1
        self.render_seconds += time.perf_counter() - t_wall
        return audio.astype(np.float32)

    def _check_inside(self, poses: np.ndarray) -> None:
        mics = mic_positions(self.geo, poses, self.scenario.array_height)
        r = self.scenario.room
        bad = np.any((mics < r.origin + 0.01) | (mics > r.origin + r.size - 0.01), axis=(1, 2))
        if bad.any():
            p = poses[int(np.argmax(bad))]
            raise InputError(f"the array at ({p[0]:.2f}, {p[1]:.2f}) has mics outside the room "
                             f"({r.bounds_text()})")

    def _noise(self, n0: int, n1: int, clean: np.ndarray) -> np.ndarray:
        scn = self.scenario
        out = np.zeros_like(clean)
        if self._noise_gain is None:
            p_sig = float(np.mean(clean.astype(np.float64) ** 2))
            if p_sig <= 0:
                return out  # silent so far: the level is set by the first sound
            diffuse = (math.sqrt(p_sig / 10 ** (scn.snr_db / 10))
                       if math.isfinite(scn.snr_db) else 0.0)
            sensor = (math.sqrt(p_sig / 10 ** (scn.sensor_snr_db / 10))
                      if math.isfinite(scn.sensor_snr_db) else 0.0)
            self._noise_gain = (diffuse, sensor)
        g_d, g_s = self._noise_gain
        if g_d == 0 and g_s == 0:
            return out
        blk = int(NOISE_BLOCK_S * self.fs)
        for j in range(n0 // blk, (n1 - 1) // blk + 1):
            d, s = self._noise_block(j, blk)
            a, b = max(n0, j * blk), min(n1, (j + 1) * blk)
            out[:, a - n0:b - n0] += g_d * d[:, a - j * blk:b - j * blk]
            out[:, a - n0:b - n0] += g_s * s[:, a - j * blk:b - j * blk]
        return out

    def _noise_block(self, j: int, blk: int) -> tuple[np.ndarray, np.ndarray]:
        if j not in self._noise_cache:
            self._noise_cache = {k: v for k, v in self._noise_cache.items() if k >= j - 1}
            seed = self.scenario.seed
            d = ac.coherent_noise(self._mix, blk, np.random.default_rng([seed, 202, j]),
                                  self._shape)
            d /= np.float32(math.sqrt(float(np.mean(d.astype(np.float64) ** 2))))
            s = np.random.default_rng([seed, 303, j]).standard_normal(d.shape, dtype=np.float32)
            self._noise_cache[j] = (d, s)
        return self._noise_cache[j]

    def truth(self) -> dict:
        """truth.json of what was rendered (the speakers, room and noise, as the batch
        renderer writes them; evaluate.load_truth reads it)."""
        scn, model, r = self.scenario, self.model, self.scenario.room
        lo, hi = r.origin, r.origin + r.size
        dur = self.t
        return {
            "scenario": scn.name, "description": scn.description, "seed": scn.seed,
            "sample_rate": self.fs, "duration_s": dur, "rendering": "causal segments",
            "room": {"kind": "shoebox", "x": [float(lo[0]), float(hi[0])],
                     "y": [float(lo[1]), float(hi[1])], "z": [float(lo[2]), float(hi[2])],
                     "reverb": r.reverb},
            "rt20_s": model.rt20_s, "rt20_target_s": r.rt20,
            "snr_db": scn.snr_db if math.isfinite(scn.snr_db) else None,
            "map": scn.map,
            "speakers": [
                {"id": sp.id, "label": sp.label, "x": float(sp.position[0]),
                 "y": float(sp.position[1]), "z": float(sp.position[2]),
                 "sound": str(sp.sound) if sp.sound else f"library:{sp.label}",
                 "active": active_intervals(sp, dur), "gain_db": sp.gain_db}
                for sp in scn.speakers],
            "key_poses": self.keys,
            "render_seconds": round(self.render_seconds, 3),
        }
