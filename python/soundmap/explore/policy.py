"""Choosing the next goal (issue #18): candidates in free space, scored by the expected
information gain on the source map per unit of travel time, planned with the robot's A*/OMPL
planner and curvature-polynomial trajectories.

Per decision:
1. candidates: uniform draws in the free space of the map inflated by the robot radius plus
   the planner's path clearance, plus viewpoints that see each map source across its largest
   uncertainty (2.5 m from it, both sides); draws in an obstacle are logged and skipped;
2. travel: one Dijkstra search on the same inflated 8-connected grid gives every candidate's
   shortest path and length (travel time = length / the planner's mean speed + the in-place
   turn + a fixed 12 s per goal); unreachable candidates are logged and skipped;
3. score: (weighted log-det gain + weighted expected conversions + coverage) / travel time,
   with bearings taken along the path (``soundmap.explore.gain``); coverage values the free
   area the path brings within hearing range (4 m) for the first time, at the prior density of
   one unheard source per 20 m^2, each worth the log-det gain of positioning it from the
   hearing disc to the target;
4. plan: the best candidates in order through ``soundmap.robot.plan_trajectory`` until one
   plans; a planner refusal is logged with its reason and the next candidate is tried.

Everything here reads only the occupancy map, the robot's estimated pose and the source map.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from soundmap.errors import InputError
from soundmap.explore.gain import (
    TARGET_SIGMA,
    BearingModel,
    Target,
    direction_hypotheses,
    expected_gain,
    inv2,
    major_std,
)
from soundmap.robot.maps import FREE, OccupancyMap
from soundmap.robot.planning import Trajectory, plan_trajectory

HEAR_RADIUS = 4.0  # m: a path brings the free space this close within hearing range
SOURCE_DENSITY = 1.0 / 20.0  # prior unheard sources per m^2 (the paper room: 11 in 180 m^2)
# s added to every goal's travel time. Not a physical start-up time: the rate gain / time is
# myopic (a 0.3-m hop that gains a little in 2 s outranks a drive that gains much more), and a
# fixed cost per goal makes it weigh what a goal brings as a whole. 2 -> 12 s on the dev rooms
# (randroom-6, -9..-12 seeds 0, 1; -13..-17 seed 0): 14 -> 15 of 15 runs positioned all they
# heard, shorter in 13 of the 14 both completed (296 against 369 m); 6, 20 and 30 s were worse.
GOAL_OVERHEAD_S = 12.0
PATH_STEP_NODES = 6  # grid nodes between bearing positions along a path (0.6-0.85 m)
UNIFORM_CANDIDATES = 24
MAX_PLAN_TRIES = 6
# A plan that takes far longer than its candidate's estimate was scored on a time it will not
# keep (a hop that crawls at the steering-rate limit); the next candidate is tried instead.
SLOW_PLAN_FACTOR, SLOW_PLAN_SLACK_S = 3.0, 5.0
VIEW_DISTANCE = 2.5  # m from a source, across its largest uncertainty
# The sector of crossing views in front of a source (also the route policy's): this far from
# it, within this angle of the across direction (its covariance's minor axis).
VIEW_MIN_M, VIEW_MAX_M = 1.5, 3.0
VIEW_CONE_DEG = 35.0
# (distance m, angle deg off the across direction) tried in order for a view that is free
VIEW_OFFSETS = ((VIEW_DISTANCE, 0.0), (2.0, 20.0), (2.0, -20.0), (VIEW_MIN_M, 0.0),
                (VIEW_MAX_M, 0.0), (VIEW_DISTANCE, VIEW_CONE_DEG),
                (VIEW_DISTANCE, -VIEW_CONE_DEG), (VIEW_MIN_M, VIEW_CONE_DEG),
                (VIEW_MIN_M, -VIEW_CONE_DEG))
KEEP_RADIUS = 0.5  # m: a winner this close to the goal being driven to keeps its plan
INTEREST_WEIGHT = 9.0  # weight 1 + 9 p(LABEL | a library class): a sure LABEL counts 10 times


@dataclass
class Candidate:
    xy: tuple[float, float]
    kind: str  # "uniform" | "view:<source id>" | "current" (the goal being driven to)
    status: str = "scored"  # scored | in_obstacle | unreachable | planner: <reason> | chosen | kept
    path_m: float | None = None
    time_s: float | None = None
    gain: float | None = None
    conversions: float | None = None
    coverage: float | None = None
    score: float | None = None

    def to_json(self) -> dict:
        d: dict = {"x": round(self.xy[0], 3), "y": round(self.xy[1], 3), "kind": self.kind,
                   "status": self.status}
        for k in ("path_m", "time_s", "gain", "conversions", "coverage", "score"):
            v = getattr(self, k)
            if v is not None:
                d[k] = round(float(v), 5)
        return d


@dataclass
class Decision:
    t: float
    reason: str
    pose: tuple[float, float, float]
    candidates: list[Candidate] = field(default_factory=list)
    goal: tuple[float, float] | None = None
    plan: Trajectory | None = None
    note: str = ""
    wall_ms: float = 0.0
    cpu_ms: float = 0.0
    kept: bool = False  # the plan being driven was kept (no planning)
    sources: list[dict] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"t": round(self.t, 3), "reason": self.reason,
                "pose": [round(v, 4) for v in self.pose],
                "goal": None if self.goal is None else [round(v, 3) for v in self.goal],
                "plan_length_m": None if self.plan is None else round(self.plan.length, 3),
                "plan_duration_s": None if self.plan is None else round(self.plan.duration, 3),
                "note": self.note, "decision_ms": round(self.wall_ms, 2),
                "decision_cpu_ms": round(self.cpu_ms, 2), "kept": self.kept,
                "sources": self.sources,
                "candidates": [c.to_json() for c in self.candidates]}


def interest_probability(probabilities: dict[str, float], label: str) -> float:
    """p(label) among the library's classes: the source map's label posterior with its
    open-set hypothesis "unknown" taken out. A sound the map still calls unknown (its frames
    are not consistently near enough one model to name it) keeps the ranking of the classes it
    resembles, and the most label-like of such sounds is the one to investigate; a sound
    labelled as another class gets ~0. Uniform when no class has any mass."""
    closed = {k: v for k, v in probabilities.items() if k != "unknown"}
    total = sum(closed.values())
    if not closed:
        return 0.0
    if not total > 0.0:
        return 1.0 / len(closed) if label in closed else 0.0
    return float(closed.get(label, 0.0) / total)


def _source_json(tg: Target) -> dict:
    """A decision's view of one map source: a position's mean and 1-sigma major axis (m), or a
    direction-only source's vantage point (what the decision read; explore.json)."""
    d: dict = {"id": tg.id, "positioned": tg.positioned, "label": tg.label,
               "weight": round(tg.weight, 3), "heard": round(tg.heard, 3)}
    if tg.positioned:
        d.update(x=round(float(tg.xy[0, 0]), 3), y=round(float(tg.xy[0, 1]), 3),
                 std_m=round(float(major_std(inv2(tg.info[0]))), 4))
    else:
        d["from"] = [round(float(v), 3) for v in tg.origin]
    return d


class GridPaths:
    """Shortest paths on the inflated 8-connected grid (one Dijkstra per decision)."""

    def __init__(self, occ: OccupancyMap, inflate: float) -> None:
        from scipy.sparse import coo_matrix

        self.grid = occ.inflated(inflate)
        free = self.grid.cells == FREE
        self.free = free
        h, w = free.shape
        idx = np.full(free.shape, -1, np.int64)
        iy, ix = np.nonzero(free)
        idx[iy, ix] = np.arange(len(iy))
        self.idx, self.iy, self.ix = idx, iy, ix
        res = self.grid.resolution
        rows, cols, wts = [], [], []
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            y2, x2 = iy + dy, ix + dx
            ok = (y2 >= 0) & (y2 < h) & (x2 >= 0) & (x2 < w)
            ok[ok] &= free[y2[ok], x2[ok]]
            a, b = idx[iy[ok], ix[ok]], idx[y2[ok], x2[ok]]
            rows += [a, b]
            cols += [b, a]
            wts += [np.full(len(a), res * math.hypot(dx, dy))] * 2
        n = len(iy)
        self.graph = coo_matrix((np.concatenate(wts), (np.concatenate(rows),
                                                       np.concatenate(cols))),
                                shape=(n, n)).tocsr()

    def xy(self, nodes: np.ndarray) -> np.ndarray:
        g = self.grid
        return np.stack([g.origin[0] + (self.ix[nodes] + 0.5) * g.resolution,
                         g.origin[1] + (self.iy[nodes] + 0.5) * g.resolution], axis=1)

    def node(self, x: float, y: float) -> int:
        """The grid node of (x, y), or -1 when it is not free."""
        ix, iy = self.grid.cell_of(x, y)
        if 0 <= ix < self.grid.width and 0 <= iy < self.grid.height:
            return int(self.idx[iy, ix])
        return -1

    def nearest_node(self, x: float, y: float) -> int:
        n = self.node(x, y)
        if n >= 0:
            return n
        p = self.xy(np.arange(len(self.ix)))
        return int(np.argmin(np.hypot(p[:, 0] - x, p[:, 1] - y)))

    def search(self, start: int) -> tuple[np.ndarray, np.ndarray]:
        from scipy.sparse.csgraph import dijkstra

        dist, pred = dijkstra(self.graph, indices=start, return_predecessors=True)
        return dist, pred

    def views(self, pred: np.ndarray, dist: np.ndarray, start: int, goals: np.ndarray,
              step: int, speed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Bearing positions along every goal's shortest path, all goals at once: every
        ``step``-th node walking back from the goal (pointer jumping on the predecessor array).
        Returns views (C, K, 2), the seconds each stands for (C, K; 0 past the path's start)
        and the first node at least 0.4 m along each path (C, 2; for the initial turn)."""
        cur = goals.astype(np.int64).copy()
        rec = [cur.copy()]
        while np.any(cur != start):
            for _ in range(step):
                at = cur == start
                cur = np.where(at, start, pred[np.where(at, 0, cur)])
            rec.append(cur.copy())
        r = np.stack(rec, axis=1)  # (C, K + 1), goal first, start last
        d = dist[r]
        dt = (d[:, :-1] - d[:, 1:]) / speed  # the stretch each view point stands for
        xy = self.xy(r[:, :-1].ravel()).reshape(len(goals), -1, 2)
        near = np.where(d[:, :-1] >= 0.4, d[:, :-1], np.inf)
        k = np.argmin(near, axis=1)  # the recorded node nearest the start past 0.4 m
        first = xy[np.arange(len(goals)), k]
        return xy, dt, first


class Explorer:
    """The exploring policy (module docstring). ``decide`` is called with what the robot
    knows at time t: its estimated pose, the source map, where it has been."""

    def __init__(self, occ: OccupancyMap, planning, source_map, *, interest: str | None = None,
                 seed: int = 0) -> None:
        self.occ = occ
        self.planning = planning
        self.model = BearingModel.from_config(source_map)
        self.interest = interest
        self.seed = seed
        self.paths = GridPaths(occ, planning.robot_radius + planning.path_clearance)
        self.count = 0
        # coverage grid: 1-m cells of the free space
        g = self.paths
        pts = g.xy(np.arange(len(g.ix)))
        cells = np.unique(np.floor(pts).astype(np.int64), axis=0)
        self.cover_xy = cells + 0.5
        self.covered = np.zeros(len(cells), bool)
        r = HEAR_RADIUS
        self.new_source_value = 2.0 * math.log((r / 2.0) / TARGET_SIGMA)  # nats

    def visit(self, xy: np.ndarray) -> None:
        """Mark the free space within hearing range of the driven poses (N, 2)."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        if len(xy):
            d2 = np.min(((self.cover_xy[:, None, :] - xy[None, :, :]) ** 2).sum(-1), axis=1)
            self.covered |= d2 <= HEAR_RADIUS**2

    # ---- the source map as targets ------------------------------------------------------
    def targets(self, sources, t: float) -> list[Target]:
        out = []
        for s in sources:
            span = sum(b - a for a, b in s.spans)
            age = max(t - s.first_seen, 1e-9)
            heard = 1.0 if age < 2.0 else float(np.clip(span / age, 0.1, 1.0))
            p = interest_probability(s.probabilities, self.interest) if self.interest else 0.0
            w = 1.0 + INTEREST_WEIGHT * p
            if s.kind == "position":
                cov = np.asarray(s.covariance, float)
                info = np.linalg.inv(cov + 1e-8 * np.eye(2))
                out.append(Target(s.id, True, np.array([[s.x, s.y]]), info[None], heard, w,
                                  np.array([s.x, s.y]), s.label, p))
            else:
                o = np.array(s.origin, float)
                length = self._ray_length(o, float(s.bearing))
                pts, info = direction_hypotheses(o, float(s.bearing), length, s.observations,
                                                 self.model)
                out.append(Target(s.id, False, pts, info, heard, w, o, s.label, p))
        return out

    def _ray_length(self, o: np.ndarray, bearing: float) -> float:
        """Length of the ray inside the map's known area (walls and furniture do not stop a
        sound: a loudspeaker may stand on a table), capped at the source map's max range."""
        step = self.occ.resolution
        r = np.arange(step, self.model.max_range, step)
        x, y = o[0] + r * math.cos(bearing), o[1] + r * math.sin(bearing)
        ix = np.floor((x - self.occ.origin[0]) / step).astype(int)
        iy = np.floor((y - self.occ.origin[1]) / step).astype(int)
        ok = (ix >= 0) & (ix < self.occ.width) & (iy >= 0) & (iy < self.occ.height)
        known = np.zeros(len(r), bool)
        known[ok] = self.occ.cells[iy[ok], ix[ok]] >= 0
        bad = np.flatnonzero(~known)
        return float(r[bad[0]]) if len(bad) else float(r[-1])

    # ---- candidates ---------------------------------------------------------------------
    def candidates(self, targets: list[Target], rng: np.random.Generator) -> list[Candidate]:
        g = self.paths
        k = rng.choice(len(g.ix), size=min(UNIFORM_CANDIDATES, len(g.ix)), replace=False)
        out = [Candidate((float(p[0]), float(p[1])), "uniform") for p in g.xy(k)]
        for tg in targets:
            if tg.positioned:
                cov = np.linalg.inv(tg.info[0])
                w, v = np.linalg.eigh(cov)
                across = v[:, 0]  # seeing along the minor axis shrinks the major one
                centre = tg.xy[0]
            else:
                centre = tg.xy[len(tg.xy) // 2]
                u = centre - tg.origin
                across = np.array([-u[1], u[0]]) / max(np.linalg.norm(u), 1e-9)
            along = np.array([across[1], -across[0]])
            for sgn in (1.0, -1.0):
                p = self._free_view(centre, sgn * across, along)
                out.append(Candidate((float(p[0]), float(p[1])), f"view:{tg.id}"))
        return out

    def _free_view(self, centre: np.ndarray, across: np.ndarray, along: np.ndarray
                   ) -> np.ndarray:
        """The first free point of VIEW_OFFSETS (the view straight across at VIEW_DISTANCE
        first): loudspeakers stand by walls and furniture, where the straight view fell in an
        obstacle for 37-56 % of the view candidates of two runs (randroom-1, -3), so a source
        by a wall had no viewpoint at all. Returns the straight view when none is free (it is
        logged in_obstacle)."""
        for dist, ang in VIEW_OFFSETS:
            a = math.radians(ang)
            p = centre + dist * (math.cos(a) * across + math.sin(a) * along)
            if self.paths.node(float(p[0]), float(p[1])) >= 0:
                return p
        return centre + VIEW_DISTANCE * across

    # ---- the decision -------------------------------------------------------------------
    def decide(self, t: float, pose: tuple[float, float, float], sources, reason: str,
               driving_to: tuple[float, float] | None = None) -> Decision:
        """The next goal. ``driving_to`` is the goal of the plan being driven (None when it is
        done): it competes as a candidate, and when it wins (or the winner lies within
        KEEP_RADIUS of it) the plan is kept without planning again."""
        t_wall = time.perf_counter()
        t_cpu = time.thread_time()
        rng = np.random.default_rng([self.seed, 4401, self.count])
        self.count += 1
        dec = Decision(t, reason, tuple(float(v) for v in pose))  # type: ignore[arg-type]
        targets = self.targets(sources, t)
        dec.sources = [_source_json(tg) for tg in targets]
        cands = self.candidates(targets, rng)
        if driving_to is not None:
            cands.append(Candidate((float(driving_to[0]), float(driving_to[1])), "current"))
        dec.candidates = cands
        g = self.paths
        start = g.nearest_node(pose[0], pose[1])
        dist, pred = g.search(start)
        scored, nodes = [], []
        for c in cands:
            n = g.node(*c.xy)
            if n < 0:
                c.status = "in_obstacle"
            elif not np.isfinite(dist[n]):
                c.status = "unreachable"
            else:
                scored.append(c)
                nodes.append(n)
        if scored:
            vv, dd, first = g.views(pred, dist, start, np.array(nodes), PATH_STEP_NODES,
                                    self.planning.mean_speed)
            for i, c in enumerate(scored):
                c.path_m = float(dist[nodes[i]])
                head = first[i] - np.array(pose[:2])
                turn = abs(math.remainder(math.atan2(head[1], head[0]) - pose[2], 2 * math.pi))
                spin = turn / self.planning.max_angular_speed if \
                    turn > math.radians(self.planning.spin_threshold_deg) else 0.0
                c.time_s = c.path_m / self.planning.mean_speed + spin + GOAL_OVERHEAD_S
            gain, conv, _ = expected_gain(targets, vv, dd, self.model)
            cover = self._coverage(vv, dd) * self.unheard_weight(targets)
            for i, c in enumerate(scored):
                c.gain, c.conversions, c.coverage = float(gain[i]), float(conv[i]), \
                    float(cover[i])
                c.score = (c.gain + c.conversions + c.coverage) / c.time_s
        order = sorted(scored, key=lambda c: -(c.score or 0.0))
        if (driving_to is not None and order
                and math.dist(order[0].xy, driving_to) <= KEEP_RADIUS):
            order[0].status = "kept"
            dec.goal = (float(driving_to[0]), float(driving_to[1]))
            dec.kept = True
            dec.note = "same goal as the plan being driven: kept"
            return self._stamp(dec, t_wall, t_cpu)
        chosen, tries = self.plan_first(pose, order)
        if chosen is not None:
            dec.goal, dec.plan = chosen
        else:
            dec.note = (f"no candidate planned ({len(scored)} reachable, {tries} tried): "
                        "the robot waits and decides again")
        return self._stamp(dec, t_wall, t_cpu)

    @staticmethod
    def _stamp(dec: Decision, t_wall: float, t_cpu: float) -> Decision:
        # wall time depends on what else the machine runs; the thread's CPU time does not
        dec.wall_ms = 1000.0 * (time.perf_counter() - t_wall)
        dec.cpu_ms = 1000.0 * (time.thread_time() - t_cpu)
        return dec

    def plan_first(self, pose: tuple[float, float, float], order: list[Candidate]
                   ) -> tuple[tuple[tuple[float, float], Trajectory] | None, int]:
        """Plan to the candidates in order (at most MAX_PLAN_TRIES) until the planner accepts
        one: ((goal, trajectory) or None, tries). A refused candidate keeps the planner's
        reason in its status ("planner: ..."), so an unreachable goal or a goal inside an
        obstacle costs one try, never a stall."""
        tries = 0
        for c in order:
            if tries >= MAX_PLAN_TRIES:
                break
            tries += 1
            try:
                plan = plan_trajectory(self.occ, pose, [c.xy], self.planning)
            except InputError as e:
                c.status = f"planner: {e}"
                continue
            took = float(plan.duration)
            if c.time_s is not None and took > SLOW_PLAN_FACTOR * c.time_s + SLOW_PLAN_SLACK_S:
                c.status = (f"planner: too slow ({took:.1f} s for {float(plan.length):.2f} m, "
                            f"scored on {c.time_s:.1f} s)")
                continue
            c.status = "chosen"
            return (c.xy, plan), tries
        return None, tries

    def unheard_weight(self, targets: list[Target]) -> float:
        """The interest weight of the sounds not heard yet (the coverage term): 1 + 9 times the
        chance that the sound of interest is none of the map's sources, 1 - max p(LABEL) over
        them. While nothing heard resembles LABEL the robot looks for new sounds; once a
        source favours it, that source carries the weight instead. 1 without an interest."""
        if not self.interest:
            return 1.0
        return 1.0 + INTEREST_WEIGHT * (1.0 - max((tg.interest for tg in targets), default=0.0))

    def _coverage(self, views: np.ndarray, dt: np.ndarray) -> np.ndarray:
        todo = ~self.covered
        if not todo.any():
            return np.zeros(len(views))
        cells = self.cover_xy[todo]
        # every other view (1.6 m apart) is enough at a 4-m hearing radius
        v, live = views[:, ::2], dt[:, ::2] > 0
        d2 = ((v[:, :, None, :] - cells[None, None, :, :]) ** 2).sum(-1)  # (C, V, K)
        near = np.any((d2 <= HEAR_RADIUS**2) & live[:, :, None], axis=1)
        return near.sum(axis=1) * SOURCE_DENSITY * self.new_source_value
