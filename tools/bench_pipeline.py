"""Benchmark of the whole audition chain (issue 7, acceptance 5): the online pipeline
(DSBF > MLF > FBS > PCMs > streams > RANSAC triangulation, poses given) on the paper-mapping
scene, 32 channels, one core, audio streamed from the file hop by hop; its real-time factor and
peak memory, then the same with the MRPT particle filter giving the poses (simulated odometry
and laser, as `soundmap demo`; the filter's own share timed apart), next to a peer measured in
the same run: the "pile of pyroomacoustics scripts" a user would write instead (per frame:
pyroomacoustics STFT + SRP-PHAT localization told the true source count + MFCC/k-NN
identification from scikit-learn, on the reference mic).

Each side runs in its own process pinned to one core, so peak RSS is its own. The peer is timed
on --peer-frames frames spread over the recording and extrapolated (it is too slow to run all).

    PYTHONPATH=python python tools/bench_pipeline.py [--seconds 60] [--peer-frames 60]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

# Peak memory is the process's own VmHWM: ru_maxrss would carry the parent's peak across exec.
HWM = r"""
def hwm_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
"""

# The online pipeline on the recording, poses given, pinned to one core: set-up, then every hop
# pushed as it is read (the part timed).
SETUP = r"""
import json, os, sys, time
os.sched_setaffinity(0, {0})
import numpy as np, soundfile as sf
from soundmap import Config
from soundmap.io import ArrayGeometry, read_poses
from soundmap.pipeline import GivenPoses, Pipeline
from soundmap.runner import load_models
d, mode = sys.argv[1], sys.argv[2]
cfg = Config()
poses = GivenPoses(read_poses(d + "/poses.csv"))
if mode == "filter":  # the MRPT filter on simulated odometry + laser (as `soundmap demo`)
    from soundmap.runner import localize_simulated
    from soundmap.sim import Scenario
    poses, _ = localize_simulated(Scenario.load("paper-mapping"), read_poses(d + "/poses.csv"),
                                  cfg)
filter_s = 0.0
def filter_timed(fn):
    def run(*a, **k):
        global filter_s
        t = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            filter_s += time.perf_counter() - t
    return run
poses.pose_at = filter_timed(poses.pose_at)  # the provider's own share (the filter steps)
poses.health_at = filter_timed(poses.health_at)
pipe = Pipeline(ArrayGeometry.load("soundmap32"), load_models(None, cfg), poses, cfg)
"""
PUSH = r"""
hop = cfg.frontend.hop_length
t0 = time.perf_counter(); frames = 0
with sf.SoundFile(d + "/audio.wav") as f:
    duration = f.frames / f.samplerate
    while True:
        x = f.read(hop, dtype="float32", always_2d=True)
        if len(x) < hop:
            break
        if pipe.push(np.ascontiguousarray(x.T)) is not None:
            frames += 1
wall = time.perf_counter() - t0
"""

SOUNDMAP_CHILD = HWM + SETUP + "base = hwm_mb()\n" + PUSH + r"""
pipe.finish()
print(json.dumps({"wall": wall, "frames": frames, "duration": duration, "poses_s": filter_s,
                  "sources": len(pipe.record.final_map["sources"]),
                  "rss_mb": hwm_mb(), "rss_before_mb": base}))
"""

# The same chain with each stage timed (wrappers on the pipeline's own objects): where the time
# goes; then the front-end alone on every 4th frame of the recording, the ceiling of any faster
# wiring around it.
STAGES_CHILD = SETUP + r"""
spent = {}
def timed(name, fn):
    def run(*a, **k):
        t = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            spent[name] = spent.get(name, 0.0) + time.perf_counter() - t
    return run
if hasattr(pipe, "chain"):  # the chain in C++ (issue #14): one call per hop
    pipe._push = timed("audition chain (C++: front-end, PCMs, map)", pipe._push)
else:  # a tree before issue #14 (to measure both in one sitting): the stages wired in Python
    pipe.frontend.process = timed("front-end (DSBF, MLF, FBS)", pipe.frontend.process)
    pipe.models.identify_batch = timed("PCMs", pipe.models.identify_batch)
    pipe.models.distances = timed("PCMs", pipe.models.distances)
    pipe.mapper.update = timed("streams, triangulation, source map", pipe.mapper.update)
if pipe.health is not None:
    pipe.health.update = timed("channel health", pipe.health.update)
""" + PUSH + r"""
from soundmap.frontend import Frontend
fe = Frontend(pipe.geometry, cfg.frontend)
n, fe_wall, fe_frames = cfg.frontend.frame_length, 0.0, 0
with sf.SoundFile(d + "/audio.wav") as f:
    for i in range(0, frames, 4):
        f.seek(i * hop)
        x = np.ascontiguousarray(f.read(n, dtype="float32", always_2d=True).T)
        t = time.perf_counter()
        fe._core.process(x)
        fe_wall += time.perf_counter() - t
        fe_frames += 1
# Reading the hops alone (as PUSH reads them): the other part no wiring can avoid.
t = time.perf_counter()
with sf.SoundFile(d + "/audio.wav") as f:
    while len(x := f.read(hop, dtype="float32", always_2d=True)) == hop:
        np.ascontiguousarray(x.T)
read_wall = time.perf_counter() - t
spent["pose provider (poses given)"] = filter_s
print(json.dumps({"wall": wall, "frames": frames, "stages": spent,
                  "frontend": fe_wall / fe_frames, "read": read_wall / frames}))
"""

PEER_CHILD = HWM + r"""
import json, os, sys, time
os.sched_setaffinity(0, {0})
import numpy as np, soundfile as sf, pyroomacoustics as pra
from sklearn.neighbors import KNeighborsClassifier
from soundmap.io import ArrayGeometry, read_audio
from soundmap import library
d, n_eval = sys.argv[1], int(sys.argv[2])
geo = ArrayGeometry.load("soundmap32")
fs, n, hop = 16000, 1024, 512
freq_bins = np.arange(int(700 / fs * n), int(3000 / fs * n) + 1)
doa = pra.doa.algorithms["SRP"](geo.mics[:, :2].T, fs, n, c=343.0, num_src=3,
                                azimuth=np.radians(np.arange(360.0)))
def mfcc(frame):
    spec = np.abs(np.fft.rfft(frame * np.hanning(n))) ** 2
    mel = np.linspace(0, 2595 * np.log10(1 + 8000 / 700), 42)
    hz = 700 * (10 ** (mel / 2595) - 1)
    bins = np.floor((n + 1) * hz / fs).astype(int)
    fb = np.zeros((40, n // 2 + 1))
    for m in range(1, 41):
        a, b, c = bins[m - 1], bins[m], bins[m + 1]
        fb[m - 1, a:b] = (np.arange(a, b) - a) / max(b - a, 1)
        fb[m - 1, b:c] = (c - np.arange(b, c)) / max(c - b, 1)
    e = np.log(fb @ spec + 1e-10)
    k = np.arange(40)
    return np.cos(np.pi / 40 * (k[:, None] + 0.5) * np.arange(13)[None, :]).T @ e
X, y = [], []
for label in library.classes():
    for p in library.clips(label, "train")[:3]:
        s = read_audio(p).samples[0]
        for i in range(0, len(s) - n, 4 * hop):
            X.append(mfcc(s[i:i + n])); y.append(label)
knn = KNeighborsClassifier(5).fit(np.array(X), y)
base = hwm_mb()
audio = read_audio(d + "/audio.wav", channels=geo.size).samples
total = (audio.shape[1] - n) // hop + 1
picks = np.linspace(0, total - 1, n_eval).astype(int)
t0 = time.perf_counter()
for i in picks:
    block = audio[:, i * hop:i * hop + n]
    X = pra.transform.stft.analysis(block.T, n, n // 2).transpose([2, 1, 0])  # mics x bins x frames
    doa.locate_sources(X, freq_bins=freq_bins)
    knn.predict(mfcc(block[0])[None, :])
per_frame = (time.perf_counter() - t0) / len(picks)
print(json.dumps({"per_frame": per_frame, "frames": int(total), "evaluated": len(picks),
                  "duration": audio.shape[1] / fs,
                  "rss_mb": hwm_mb(), "rss_before_mb": base}))
"""


def child(code: str, *args: str) -> dict:
    # -S carries over (a worktree run with PYTHONPATH: the children import the same soundmap)
    flags = ["-S"] if sys.flags.no_site else []
    r = subprocess.run([sys.executable, *flags, "-c", code, *args], capture_output=True,
                       text=True, env={**os.environ}, check=False)
    if r.returncode != 0:
        sys.exit(f"benchmark child failed:\n{r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="seconds of paper-mapping")
    ap.add_argument("--peer-frames", type=int, default=60, help="frames the peer is timed on")
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="soundmap-bench-pipeline-"))
    try:
        return measure(args, out)
    finally:
        shutil.rmtree(out, ignore_errors=True)  # the scene's audio (123 MB a minute)


def measure(args: argparse.Namespace, out: Path) -> int:
    from soundmap.sim import Scenario, render

    sim = render(Scenario.load("paper-mapping"), out_dir=out, duration=args.seconds)
    print(f"scene: paper-mapping, {sim.audio.shape[1] / sim.sample_rate:.0f} s, "
          f"{sim.audio.shape[0]} channels, 11 loudspeakers ({out})")
    del sim
    s = child(SOUNDMAP_CHILD, str(out), "given")
    m = child(SOUNDMAP_CHILD, str(out), "filter")
    st = child(STAGES_CHILD, str(out), "given")
    p = child(PEER_CHILD, str(out), str(args.peer_frames))
    s_frame = s["wall"] / s["frames"]
    rt = s["duration"] / s["wall"]
    print(f"soundmap online pipeline, poses given: {s['frames']} frames in {s['wall']:.2f} s = "
          f"{1000 * s_frame:.3f} ms/frame, {rt:.1f}x real time on one core "
          f"(target >= 100x: {'PASS' if rt >= 100 else 'FAIL'})")
    print(f"  peak RSS {s['rss_mb']:.0f} MB (after set-up, before the first hop: "
          f"{s['rss_before_mb']:.0f} MB; target <= 150 MB: "
          f"{'PASS' if s['rss_mb'] <= 150 else 'FAIL'})")
    m_rt = m["duration"] / m["wall"]
    print(f"soundmap online pipeline, MRPT filter in the loop: {1000 * m['wall'] / m['frames']:.3f}"
          f" ms/frame, {m_rt:.1f}x real time (target >= 30x: {'PASS' if m_rt >= 30 else 'FAIL'});"
          f" the filter's own share {1000 * m['poses_s'] / m['frames']:.3f} ms/frame "
          f"({100 * m['poses_s'] / m['wall']:.1f} %), the chain without it "
          f"{m['duration'] / (m['wall'] - m['poses_s']):.1f}x; peak RSS {m['rss_mb']:.0f} MB")
    hop_s = 0.032  # one 512-sample hop at 16 kHz: the real-time budget of a frame
    rest = st["wall"] - sum(st["stages"].values())
    print(f"  by stage (a second run, each stage timed; {1000 * st['wall'] / st['frames']:.3f} "
          "ms/frame with the timers):")
    for name, sec in [*st["stages"].items(), ("the rest (reading, Python wiring, records)",
                                               rest)]:
        ms = 1000 * sec / st["frames"]
        print(f"    {name:<44} {ms:6.3f} ms/frame ({100 * sec / st['wall']:4.1f} %)")
    fe = st["frontend"]
    print(f"  the front-end (DSBF, MLF, FBS) alone: {1000 * fe:.3f} ms/frame = {hop_s / fe:.0f}x "
          "real time: no wiring of the chain around it can be faster")
    rd = st["read"]
    print(f"  reading the hops alone (soundfile, as above): {1000 * rd:.3f} ms/frame; with the "
          f"front-end: {1000 * (fe + rd):.3f} ms/frame = {hop_s / (fe + rd):.0f}x real time, the "
          "ceiling of the pipeline (poses given)")
    f_frame = m["poses_s"] / m["frames"]
    print(f"  the MRPT filter alone (its steps at the sensor rate): {1000 * f_frame:.3f} ms/frame "
          f"= {hop_s / f_frame:.1f}x real time, the ceiling with it in the loop; with the "
          f"front-end and the reading: {hop_s / (f_frame + fe + rd):.1f}x")
    p_rt = 0.032 / p["per_frame"]
    print(f"peer (pra STFT + SRP-PHAT + MFCC/k-NN): {1000 * p['per_frame']:.1f} ms/frame "
          f"(timed on {p['evaluated']} frames), {p_rt:.2f}x real time; peak RSS "
          f"{p['rss_mb']:.0f} MB")
    print(f"ratio: soundmap is {p['per_frame'] / s_frame:.0f}x faster per frame than the peer")
    return 0


if __name__ == "__main__":
    sys.exit(main())
