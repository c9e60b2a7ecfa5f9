"""The closed loop of issue #18: the robot drives, hears, maps and decides where to go next.

Per 1-s segment: the simulator renders the segment the robot is driving
(``soundmap.sim.causal.CausalRenderer``), simulated odometry and laser along it feed the MRPT
particle filter, the audio goes hop by hop through the audition chain (``Pipeline.push``), and
the source map is read. A decision follows when the goal is reached, a new map source appeared,
or ``replan_s`` passed; it sees only the occupancy map, the particle filter's pose and the source
map at that time, and the motion it picks is rendered next. Nothing after t is used at t.

``policy = "route"`` plans and commits to a route through the neighbourhoods of what is
unfinished (``soundmap.explore.route``). ``policy = "tour"`` drives the scenario's own fixed
path (the paper's tour) through the same loop. The truth (loudspeaker positions) is used only
to score the run, never by a decision.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import time
from dataclasses import dataclass, field

import numpy as np

from soundmap.config import Config
from soundmap.errors import InputError
from soundmap.explore.gain import TARGET_SIGMA
from soundmap.explore.policy import Decision, Explorer
from soundmap.explore.route import RoutePlanner
from soundmap.pipeline import GivenPoses, LocalizedPoses, Pipeline, PoseProvider, SensorStep
from soundmap.robot import OccupancyMap, ParticleFilterLocalizer, simulate_sensors
from soundmap.sim import trajectory as tj
from soundmap.sim.causal import CausalRenderer
from soundmap.sim.render import build_trajectory
from soundmap.sim.scenario import Scenario

POSITIONED_M = 0.2  # within 200 mm ...
POSITIONED_RADIUS_M = 2 * TARGET_SIGMA  # ... with a 2-sigma radius <= 0.3 m
POLICIES = ("explore", "route", "tour")


@dataclass
class ExploreSettings:
    policy: str = "explore"
    budget_s: float = 120.0
    interest: str | None = None
    seed: int = 0
    segment_s: float = 1.0  # rendering / event-check period
    replan_s: float = 4.0  # a decision at least this often
    true_poses: bool = False  # the simulator's poses instead of the particle filter
    keep_audio: bool = False
    stop_when_positioned: bool = False  # end the run once every loudspeaker is positioned


@dataclass
class SpeakerProgress:
    id: int
    label: str
    x: float
    y: float
    heard_at_s: float | None = None
    heard_at_m: float | None = None
    positioned_at_s: float | None = None  # first time within 200 mm with 2-sigma <= 0.3 m
    positioned_at_m: float | None = None
    positioned: bool = False  # at the end
    error_mm: float | None = None  # at the end, its matched position source


@dataclass
class ExploreResult:
    settings: ExploreSettings
    scenario: Scenario
    decisions: list[Decision]
    speakers: list[SpeakerProgress]
    record: object  # soundmap.results.RunRecord
    truth: dict
    true_poses: object  # soundmap.io.Poses
    path_length_m: float
    time_s: float
    all_positioned_at_s: float | None
    all_positioned_at_m: float | None
    timeline: list[dict] = field(default_factory=list)  # per segment: t, path, counts
    decision_points: list[tuple[float, float, float]] = field(default_factory=list)
    audio: np.ndarray | None = None
    wall: dict = field(default_factory=dict)
    occupancy: OccupancyMap | None = None

    def exploration_metrics(self) -> dict:
        """metrics.json ``exploration``."""
        return {"policy": self.settings.policy, "path_length_m": round(self.path_length_m, 3),
                "time_s": round(self.time_s, 3),
                "positioned": sum(s.positioned for s in self.speakers),
                "sources": len(self.speakers),
                "all_positioned_at_s": self.all_positioned_at_s,
                "all_positioned_at_m": self.all_positioned_at_m,
                "interest": self.settings.interest, "budget_s": self.settings.budget_s,
                "decisions": len(self.decisions),
                "speakers": [s.__dict__ for s in self.speakers]}


class _Motion:
    """The robot's true motion: the current plan (shifted onto the true pose where it started)
    or the fixed tour; the pose is held after the end."""

    def __init__(self, traj: tj.Trajectory, t0: float, end: float) -> None:
        self.traj, self.t0, self.end = traj, t0, end

    def at(self, times: np.ndarray) -> np.ndarray:
        return self.traj.at(np.asarray(times, float) - self.t0)

    def done(self, t: float) -> bool:
        return t >= self.end - 1e-9


def _score(sources, speakers: list[SpeakerProgress]) -> tuple[set[int], set[int], dict]:
    """(heard ids, positioned ids, speaker id -> error m) of the map against the truth."""
    from soundmap.evaluate import Speaker, score_map_sources
    from soundmap.pipeline import map_source_json

    spk = [Speaker(s.id, s.label, s.x, s.y, []) for s in speakers]
    js = [map_source_json(s) for s in sources]
    heard = {row["speaker"] for row in score_map_sources(js, spk)["assignment"]}
    tight = [j for j, s in zip(js, sources, strict=True) if s.kind == "position"
             and 2 * math.sqrt(max(np.linalg.eigvalsh(np.asarray(s.covariance))[-1], 0.0))
             <= POSITIONED_RADIUS_M]
    res = score_map_sources(tight, spk, source_gate_m=POSITIONED_M)
    pos = {row["speaker"] for row in res["assignment"]}
    err = {row["speaker"]: row["error_mm"] / 1000.0 for row in res["assignment"]}
    return heard, pos, err


def run_exploration(scenario: Scenario, settings: ExploreSettings, config: Config | None = None,
                    models=None, *, on_segment=None) -> ExploreResult:
    """Run the closed loop (module docstring) for ``settings.budget_s`` seconds."""
    from soundmap.io.arrays import ArrayGeometry

    if settings.policy not in POLICIES:
        raise InputError(f"policy must be one of {', '.join(POLICIES)}, got {settings.policy!r}")
    from soundmap.limits import MAX_EXPLORE_SECONDS

    if not 1.0 < settings.budget_s <= MAX_EXPLORE_SECONDS:
        raise InputError(f"--budget-s must be > 1 s and at most {MAX_EXPLORE_SECONDS:g} s (the "
                         f"limit: the loop renders every second of it), got {settings.budget_s}")
    cfg = config or Config()
    # A sound whose bearings fit a wall image only because it was heard from one place stays
    # on the map as a direction-only source (source_map.reflection_needs_parallax): the loop's
    # job is to go and decide it. Both policies run with it, so the comparison stays fair.
    cfg = dataclasses.replace(cfg, source_map=dataclasses.replace(
        cfg.source_map, reflection_needs_parallax=True))
    if models is None:
        from soundmap.runner import load_models

        models = load_models(None, cfg)
    if settings.interest is not None and settings.interest not in list(models.labels):
        raise InputError(f"--interest {settings.interest!r} is not a label of the models; "
                         f"labels: {', '.join(models.labels)}")
    wall0 = time.perf_counter()
    occ = OccupancyMap.load(scenario.map or "paper_room")
    tour = build_trajectory(scenario.with_duration(float(settings.budget_s)))
    start = tour.at(np.array([0.0]))[0]
    budget = float(settings.budget_s)
    renderer = CausalRenderer(scenario, budget)
    geo = ArrayGeometry.load(scenario.array)
    provider: PoseProvider
    loc = None
    if settings.true_poses:
        provider = _TruePoses(renderer)
    else:
        loc = ParticleFilterLocalizer(occ, cfg.localization)
        loc.init_pose(start)
        provider = LocalizedPoses(loc, [], start=(0.0, np.asarray(start)))
    pipe = Pipeline(geo, models, provider, cfg, occ)
    hop = cfg.frontend.hop_length
    explorer = None
    if settings.policy in ("explore", "route"):
        cls = RoutePlanner if settings.policy == "route" else Explorer
        explorer = cls(occ, cfg.planning, cfg.source_map, interest=settings.interest,
                       seed=settings.seed)
        explorer.visit(start[None, :2])
    speakers = [SpeakerProgress(sp.id, sp.label, float(sp.position[0]), float(sp.position[1]))
                for sp in scenario.speakers]
    sensor_rate = cfg.localization.rate_hz
    decisions: list[Decision] = []
    timeline: list[dict] = []
    audio_parts: list[np.ndarray] = []
    leftover = np.zeros((geo.size, 0), np.float32)
    t = 0.0
    path_m = 0.0
    last_pose = start.copy()
    last_sensor_pose = start.copy()
    last_sensor_k = 0
    seen: set[int] = set()
    all_at: tuple[float, float] | None = None
    wall = {"render": 0.0, "sensors": 0.0, "chain": 0.0, "decide": 0.0}
    if explorer is None:
        motion = _Motion(tour, 0.0, math.inf)
        goal: tuple[float, float] | None = None
    else:
        motion, goal, last_decision = _decide(explorer, 0.0, start, [], "start", None,
                                              decisions, wall)
    while t < budget - 1e-9:
        t1 = min(budget, round(t + settings.segment_s, 6))
        grid = np.arange(math.ceil(t * 20 + 1e-9), math.floor(t1 * 20 - 1e-9) + 1) / 20.0
        times = np.unique(np.concatenate([[t], grid, [t1]]))
        poses = motion.at(times)
        poses[0] = last_pose  # exactly continuous
        w = time.perf_counter()
        audio = renderer.advance(times, poses)
        wall["render"] += time.perf_counter() - w
        if settings.keep_audio:
            audio_parts.append(audio)
        path_m += float(np.sum(np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)))
        last_pose = poses[-1].copy()
        # odometry + laser at the filter's rate, on the global grid of sensor times
        w = time.perf_counter()
        ks = np.arange(last_sensor_k + 1, int(math.floor(t1 * sensor_rate + 1e-9)) + 1)
        if loc is not None and len(ks):
            ts = ks / sensor_rate
            truth = np.vstack([last_sensor_pose[None], renderer_pose(times, poses, ts)])
            data = simulate_sensors(occ, truth, cfg.localization,
                                    seed=int(scenario.seed) * 100_003 + int(ks[0]))
            for j in range(1, len(truth)):
                provider.add(SensorStep(float(ts[j - 1]), tuple(data.odometry[j]),  # type: ignore[union-attr]
                                        data.scans[j]))
            last_sensor_pose, last_sensor_k = truth[-1].copy(), int(ks[-1])
        wall["sensors"] += time.perf_counter() - w
        w = time.perf_counter()
        buf = np.concatenate([leftover, audio], axis=1)
        n_hops = buf.shape[1] // hop
        for k in range(n_hops):
            pipe.push(buf[:, k * hop:(k + 1) * hop])
        leftover = buf[:, n_hops * hop:]
        wall["chain"] += time.perf_counter() - w
        t = t1
        sources = pipe.map_sources()
        if explorer is not None:
            explorer.visit(poses[:, :2])
        # score (truth: evaluation only)
        heard, positioned, _ = _score(sources, speakers)
        for s in speakers:
            if s.id in heard and s.heard_at_s is None:
                s.heard_at_s, s.heard_at_m = t, round(path_m, 3)
            if s.id in positioned and s.positioned_at_s is None:
                s.positioned_at_s, s.positioned_at_m = t, round(path_m, 3)
        if all_at is None and len(positioned) == len(speakers):
            all_at = (t, round(path_m, 3))
        timeline.append({"t": t, "path_m": round(path_m, 3), "sources": len(sources),
                         "positioned_sources": sum(s.kind == "position" for s in sources),
                         "speakers_heard": len(heard), "speakers_positioned": len(positioned)})
        if on_segment:
            on_segment(t, budget)
        if all_at is not None and settings.stop_when_positioned:
            break
        if explorer is None or t >= budget - 1e-9:
            continue
        new = {s.id for s in sources} - seen
        seen |= {s.id for s in sources}
        reason = None
        if motion.done(t):
            reason = "goal_reached" if goal is not None else "retry"
        elif new:
            reason = "new_source " + ",".join(str(i) for i in sorted(new))
        elif t - last_decision >= settings.replan_s - 1e-9:
            reason = "timer"
        if reason is not None:
            pose_est = _estimated_pose(provider, t, last_pose, motion)
            motion, goal, last_decision = _decide(explorer, t, pose_est, sources, reason,
                                                  (motion, goal), decisions, wall,
                                                  true_pose=last_pose)
    pipe.finish()
    audio_all = np.concatenate(audio_parts, axis=1) if audio_parts else None
    _, positioned, err = _score(pipe.map_sources(), speakers)
    for s in speakers:
        s.positioned = s.id in positioned
        s.error_mm = round(1000 * err[s.id], 1) if s.id in err else None
    wall["total"] = time.perf_counter() - wall0
    pts = [(d.t, d.pose[0], d.pose[1]) for d in decisions]
    return ExploreResult(settings, scenario, decisions, speakers, pipe.record, renderer.truth(),
                         renderer.poses(), path_m, t,
                         all_at[0] if all_at else None, all_at[1] if all_at else None,
                         timeline, pts, audio_all, wall, occ)


def renderer_pose(times: np.ndarray, poses: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """Poses at ts interpolated on a segment's (times, poses) samples."""
    return tj.Trajectory(times, poses[:, 0], poses[:, 1], poses[:, 2]).at(ts)


class _TruePoses(PoseProvider):
    """The simulator's executed poses (``--true-poses``), causal like the filter."""

    def __init__(self, renderer: CausalRenderer) -> None:
        self.renderer = renderer

    def pose_at(self, t: float) -> tuple[float, float, float]:
        p = self.renderer.trajectory().at(np.array([t]))[0]
        return float(p[0]), float(p[1]), float(p[2])


def _estimated_pose(provider: PoseProvider, t: float, true_pose: np.ndarray,
                    motion: _Motion) -> np.ndarray:
    """Where the robot believes it is at t: its commanded pose at t corrected by the filter's
    latest error estimate (the filter's last step, at most one sensor period old; reading it
    does not advance the filter, so the chain's poses stay what they would be)."""
    if isinstance(provider, LocalizedPoses) and provider.estimates:
        te, pe = provider.estimates[-1]
        cmd = motion.at(np.array([te]))[0]
        d = pe - cmd
        d[2] = math.remainder(d[2], 2 * math.pi)
        return true_pose + d
    if isinstance(provider, GivenPoses):
        return np.asarray(provider.pose_at(t))
    return true_pose.copy()


def _decide(explorer: Explorer, t: float, pose: np.ndarray, sources, reason: str, current,
            decisions: list[Decision], wall: dict, true_pose: np.ndarray | None = None):
    """One decision; returns (motion, goal, decision time). The plan is made from the
    estimated pose and driven from the true one (the controller tracks it; the two differ by
    the localization error). A receding-horizon decision that picks the goal already being
    driven to keeps its plan (the explorer does not plan it again)."""
    driving_to = None
    if current is not None:
        motion, goal = current
        if goal is not None and not motion.done(t):
            driving_to = goal
    w = time.perf_counter()
    # No garbage collection inside a decision: a full one walks everything the run holds (85 ms
    # of this thread's CPU measured on randroom-4) and, landing in a decision, made it 50-71 ms
    # (target 50). It runs after, while the next segment is processed.
    collecting = gc.isenabled()
    gc.disable()
    try:
        dec = explorer.decide(t, (float(pose[0]), float(pose[1]), float(pose[2])), sources,
                              reason, driving_to=driving_to)
    finally:
        if collecting:
            gc.enable()
    wall["decide"] += time.perf_counter() - w
    decisions.append(dec)
    true_pose = pose if true_pose is None else true_pose
    if dec.kept:
        return motion, goal, t
    if dec.plan is None:
        hold = tj.Trajectory(np.array([0.0, 2.0]), np.full(2, true_pose[0]),
                             np.full(2, true_pose[1]), np.full(2, true_pose[2]))
        return _Motion(hold, t, t + 2.0), None, t
    p = dec.plan
    off = np.array([p.x[0], p.y[0], p.theta[0]]) - true_pose
    traj = tj.Trajectory(np.asarray(p.t, float) - float(p.t[0]), np.asarray(p.x) - off[0],
                         np.asarray(p.y) - off[1], np.asarray(p.theta) - off[2])
    return _Motion(traj, t, t + float(traj.t[-1])), dec.goal, t
