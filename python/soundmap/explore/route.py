"""A route-committing exploration policy (issue #18, ``--policy route``).

The information-gain explorer (``soundmap.explore.policy``) scores single goals 4 s apart; on
the dev rooms it positions all but one loudspeaker quickly and then drives 10-15 m for the last
one (docs/explore.md). This policy instead plans a whole route, a travelling-salesman path with
neighbourhoods, through everything that is not finished yet, and drives its first leg:

- **neighbourhoods** (sets of nodes of a coarse travel graph, ``COARSE_M`` apart):
  - a map source not yet *approached* (the robot never came within ``APPROACH_M`` of its
    estimate): the disc of that radius around it. The map's error grows with the closest
    approach (docs/explore.md: 2-6 % of it, a wall's reflections biasing one side), so a
    confident position heard only from afar is not finished: this is the source by a wall
    whose position is confidently wrong;
  - a position source approached but not at the target (1-sigma major axis > 0.15 m): the
    viewpoints that see it across its largest uncertainty, an annulus sector
    ``VIEW_MIN_M``-``VIEW_MAX_M`` from it within ``VIEW_CONE_DEG`` of its minor axis (both
    sides); a sound heard only near it gets a second, crossing pass;
  - a direction-only source: the nodes from which a pass (``PASS_S`` of hearing) would bring
    at least half of its range hypotheses to a position by the source map's own rule
    (``soundmap.explore.gain``: the expected conversion);
  - the unheard free space: the 1-m cells no driven pose came within hearing range (4 m) of,
    grouped in ``PATCH_M`` blocks (a block with fewer than ``PATCH_MIN_CELLS`` cells is left:
    at the prior density of one source per 20 m^2 it holds < 0.2 sources); a block's
    neighbourhood is the disc of ``PATCH_REACH_M`` around its cells' centroid.
  A source is finished when it is approached and at the target; a neighbourhood the robot
  arrived at ``MAX_ARRIVALS`` times without finishing it is given up (logged ``abandoned``: a
  spurious source, or one the map cannot tighten), so nothing holds the robot forever.
- **the route**: an open path from the robot through one node of every neighbourhood,
  minimizing its length (with ``--interest``: each leg weighted by 1 + the extra weight of the
  neighbourhoods still ahead, so a LABEL-like source comes early). Distances: the Dijkstra
  search from the robot on the inflated 8-connected grid (``GridPaths``) for the first leg, a
  coarse 8-connected graph's all-pairs distances (built once) between neighbourhoods. The order
  comes from nearest neighbour on the nodes, the entry node of each neighbourhood for an order
  from an exact layered dynamic programme, alternating with 2-opt and or-opt moves on the
  entry nodes (``solve_route``).
- **commitment**: the goal is the route's first entry point. A later decision (a new source,
  the 4-s timer) re-solves the route on the new map and keeps the plan being driven while the
  route through its goal costs at most ``KEEP_SLACK`` + ``KEEP_SLACK_M`` more than the best
  one: the robot is not turned around by every change of the map. When nothing is left
  (every source finished, the space heard) it decides as the information-gain explorer does.

Everything here reads only the occupancy map, the robot's estimated pose, where it has driven
and the source map.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from soundmap.explore.gain import TARGET_SIGMA, Target, expected_gain, inv2, major_std
from soundmap.explore.policy import (
    HEAR_RADIUS,
    VIEW_CONE_DEG,
    VIEW_MAX_M,
    VIEW_MIN_M,
    Candidate,
    Decision,
    Explorer,
    _source_json,
)
from soundmap.robot.maps import OccupancyMap

APPROACH_M = 3.0  # m: a source is approached once the robot came this close to its estimate
PASS_S = 3.0  # s of hearing a pass through a node stands for (1.2 m at 0.4 m/s)
PATCH_M = 5.0  # m: blocks of unheard cells
PATCH_MIN_CELLS = 4  # 1-m cells: a smaller block holds < 0.2 sources at 1 per 20 m^2
PATCH_REACH_M = HEAR_RADIUS - 1.0  # m: entering this disc hears most of a block
UNHEARD_LAST = False  # the unheard space joins the route only when no source is left in it
MAX_ARRIVALS = 2  # arrivals at a neighbourhood without finishing it before it is given up
COARSE_M = 0.4  # m between the coarse travel graph's nodes
GROUP_NODES = 12  # nodes kept per neighbourhood (the route's choice of entry point)
RESTARTS = 3  # route searches, each starting at one of the nearest neighbourhoods (with an
# interest one, from the heaviest: its weighted cost has no cheap 2-opt delta)
KEEP_SLACK, KEEP_SLACK_M = 0.1, 1.5  # the goal being driven to is kept while the route through
# it costs at most 10 % + 1.5 m more than the best: a stop, a turn and a start cost about that
NEAR_ROBOT_M = 2.0  # m: nodes this close to the robot are no goal (served where it stands):
# the planner's curvature polynomials drive a 0.6-m hop in ~17 s and a 1.6-m one in ~6.5 s
# (dev room randroom-6), against 2.5 s per metre of a long leg


@dataclass
class Group:
    """One neighbourhood of the route: ``nodes`` (coarse graph indices), what it stands for
    (``key``: "source:<id>" or "unheard:<bx>,<by>"), its interest weight, and why it is
    there (``need``: approach | views | convert | unheard)."""

    key: str
    need: str
    nodes: np.ndarray
    weight: float = 1.0
    members: np.ndarray | None = None  # every usable node of it (``nodes`` are a sample)


class CoarseGraph:
    """Nodes of the inflated grid ``COARSE_M`` apart (the free fine cell nearest each block's
    centre), joined to their 8 neighbours when the straight segment between them is free, and
    the all-pairs shortest distances between them (built once: ~1000-1500 nodes)."""

    def __init__(self, paths, step_m: float = COARSE_M) -> None:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        g = paths.grid
        res = g.resolution
        k = max(1, int(round(step_m / res)))
        iy, ix = paths.iy, paths.ix
        by, bx = iy // k, ix // k
        cy, cx = by * k + (k - 1) / 2.0, bx * k + (k - 1) / 2.0
        d2 = (iy - cy) ** 2 + (ix - cx) ** 2
        nbx = int(bx.max()) + 1
        block = by * nbx + bx
        order = np.lexsort((d2, block))
        _, first = np.unique(block[order], return_index=True)
        fine = order[first]  # fine node index of each coarse node
        self.fine = fine
        self.xy = paths.xy(fine)
        n = len(fine)
        lut = {int(b): i for i, b in enumerate(block[fine])}
        bb = block[fine]
        byy, bxx = bb // nbx, bb % nbx
        rows, cols, wts = [], [], []
        free = paths.free
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            for i in range(n):
                j = lut.get(int((byy[i] + dy) * nbx + bxx[i] + dx)) if 0 <= bxx[i] + dx < nbx \
                    else None
                if j is None:
                    continue
                a, b = fine[i], fine[j]
                s = np.linspace(0.0, 1.0, 2 * k + 2)
                yy = np.round(iy[a] + s * (iy[b] - iy[a])).astype(int)
                xx = np.round(ix[a] + s * (ix[b] - ix[a])).astype(int)
                if free[yy, xx].all():
                    w = res * math.hypot(float(iy[b] - iy[a]), float(ix[b] - ix[a]))
                    rows += [i, j]
                    cols += [j, i]
                    wts += [w, w]
        graph = coo_matrix((wts, (rows, cols)), shape=(n, n)).tocsr()
        self.dist = dijkstra(graph)  # (n, n)


def _local_search(order: list[int], sl: list[float], ml: list[list[float]],
                  el: list[float]) -> tuple[list[int], float]:
    """2-opt (segment reversal) and or-opt (move one element) on an open path from a fixed
    start, to a local optimum. ``sl[i]`` start-to-i, ``ml[i][j]`` i-to-j (symmetric), ``el``
    the extra weights (all 0: plain length, where a 2-opt move changes only its two end
    edges)."""
    k = len(order)
    weighted = any(e > 0 for e in el)

    def cost(o: list[int]) -> float:
        # legs weighted by 1 + the extra weight still ahead (plain length when unweighted)
        ahead = sum(el[i] for i in o)
        c = (1.0 + ahead) * sl[o[0]]
        for p in range(1, len(o)):
            ahead -= el[o[p - 1]]
            c += (1.0 + ahead) * ml[o[p - 1]][o[p]]
        return c

    best = cost(order)
    improved = True
    while improved:
        improved = False
        for i in range(k - 1):
            for j in range(i + 1, k):
                if weighted:
                    cand = order[:i] + order[i:j + 1][::-1] + order[j + 1:]
                    c = cost(cand)
                else:
                    a = sl[order[j]] - sl[order[i]] if i == 0 else \
                        ml[order[i - 1]][order[j]] - ml[order[i - 1]][order[i]]
                    if j + 1 < k:
                        a += ml[order[i]][order[j + 1]] - ml[order[j]][order[j + 1]]
                    if a >= -1e-9:
                        continue
                    cand = order[:i] + order[i:j + 1][::-1] + order[j + 1:]
                    c = best + a
                if c < best - 1e-9:
                    order, best, improved = cand, c, True
        for i in range(k):
            x = order[i]
            rest = order[:i] + order[i + 1:]
            if not weighted:
                # plain length: taking x out joins its neighbours; putting it back between
                # rest[j - 1] and rest[j] (j = 0: after the start; j = k - 1: at the end)
                out = (sl[x] if i == 0 else ml[order[i - 1]][x]) + \
                    (ml[x][order[i + 1]] if i + 1 < k else 0.0)
                if 0 < i < k - 1:
                    out -= ml[order[i - 1]][order[i + 1]]
                elif i == 0 and k > 1:
                    out -= sl[order[1]]
                for j in range(k):
                    if j == i:
                        continue
                    ins = (sl[x] if j == 0 else ml[rest[j - 1]][x]) + \
                        (ml[x][rest[j]] if j < k - 1 else 0.0)
                    if 0 < j < k - 1:
                        ins -= ml[rest[j - 1]][rest[j]]
                    elif j == 0:
                        ins -= sl[rest[0]]
                    if ins - out < -1e-9:
                        cand = rest[:j] + [x] + rest[j:]
                        order, best, improved = cand, best + ins - out, True
                        break
                continue
            for j in range(k):
                if j == i:
                    continue
                cand = rest[:j] + [x] + rest[j:]
                c = cost(cand)
                if c < best - 1e-9:
                    order, best, improved = cand, c, True
                    break
    return order, best


def _entry_nodes(order: list[int], d0: np.ndarray, dist: np.ndarray, groups: list[np.ndarray],
                 extra: np.ndarray) -> tuple[list[int], float]:
    """The entry node of each group for a given order: a layered shortest path (exact)."""
    k = len(order)
    ahead = float(np.sum(extra[order]))
    acc = (1.0 + ahead) * d0[groups[order[0]]]
    back = []
    for p in range(1, k):
        ahead -= extra[order[p - 1]]
        prev, nxt = groups[order[p - 1]], groups[order[p]]
        tot = acc[:, None] + (1.0 + ahead) * dist[np.ix_(prev, nxt)]
        back.append(np.argmin(tot, axis=0))
        acc = tot[back[-1], np.arange(len(nxt))]
    j = int(np.argmin(acc))
    total = float(acc[j])
    picks = [j]
    for p in range(k - 2, -1, -1):
        j = int(back[p][j])
        picks.append(j)
    picks.reverse()
    return [int(groups[order[p]][picks[p]]) for p in range(k)], total


def solve_route(d0: np.ndarray, dist: np.ndarray, groups: list[np.ndarray],
                weights: np.ndarray, rounds: int = 4) -> tuple[list[int], list[int], float]:
    """An open path from the start through one node of every group (a travelling-salesman
    path with neighbourhoods). ``d0`` (N,) distances from the start to every node, ``dist``
    (N, N) between nodes, ``groups`` node arrays, ``weights`` (G,) >= 1 (1: pure length).
    Returns (group order, chosen node per position of the order, cost), the cost being the sum
    of leg lengths each times 1 + the extra weight (w - 1) of the groups still ahead of it:
    without weights the path length; a heavier group pulls forward.

    The order first comes from nearest neighbour on the nodes (once from each of the RESTARTS
    nearest groups first; with weights once, from the heaviest); then, alternately, the exact
    entry nodes for the order and 2-opt / or-opt on the distances between those nodes, while
    the cost falls (each step can only lower it); the cheapest of the restarts wins."""
    k = len(groups)
    if k == 0:
        return [], [], 0.0
    width = max(len(gr) for gr in groups)
    pad = np.zeros((k, width), np.int64)
    live = np.zeros((k, width), bool)
    for i, gr in enumerate(groups):
        pad[i, :len(gr)], live[i, :len(gr)] = gr, True
    from_start = np.where(live, d0[pad], np.inf)  # (k, w)
    extra = np.asarray(weights, float) - 1.0
    el = extra.tolist()
    best: tuple[list[int], list[int], float] | None = None
    near = from_start.min(axis=1)
    # with weights one search, from the heaviest group (the nearest of equals) first
    firsts = ([int(np.lexsort((near, -extra))[0])] if np.any(extra > 0)
              else np.argsort(near)[:RESTARTS].tolist())
    for first in firsts:
        # nearest neighbour on the nodes: from the start into its first group (one of the
        # RESTARTS nearest), then always to the nearest node of a group not visited yet
        order = [first]
        nodes = [int(pad[first, np.argmin(from_start[first])])]
        left = np.ones(k, bool)
        left[first] = False
        while left.any():
            d = np.where(live & left[:, None], dist[nodes[-1]][pad], np.inf)
            g, j = np.unravel_index(int(np.argmin(d)), d.shape)
            order.append(int(g))
            nodes.append(int(pad[g, j]))
            left[g] = False
        nodes, total = _entry_nodes(order, d0, dist, groups, extra)
        for _ in range(rounds):
            at = np.empty(k, np.int64)
            at[order] = nodes  # the entry node of each group
            o2, _ = _local_search(list(order), d0[at].tolist(), dist[np.ix_(at, at)].tolist(),
                                  el)
            if o2 == order and _ > 0:
                break
            n2, t2 = _entry_nodes(o2, d0, dist, groups, extra)
            if t2 >= total - 1e-9:
                break
            order, nodes, total = o2, n2, t2
        if best is None or total < best[2] - 1e-9:
            best = (order, nodes, total)
    assert best is not None
    order, nodes, total = best
    return order, nodes, total


class RoutePlanner(Explorer):
    """The route-committing policy (module docstring)."""

    def __init__(self, occ: OccupancyMap, planning, source_map, *, interest: str | None = None,
                 seed: int = 0) -> None:
        super().__init__(occ, planning, source_map, interest=interest, seed=seed)
        self.coarse = CoarseGraph(self.paths)
        self.trail = np.zeros((0, 2))  # driven positions, ~0.1 m apart
        self.arrivals: dict[str, int] = {}
        self.heading_for: str | None = None  # the group of the goal being driven to

    def visit(self, xy: np.ndarray) -> None:
        super().visit(xy)
        xy = np.asarray(xy, float).reshape(-1, 2)
        if len(xy):
            keep = [xy[0]] if not len(self.trail) or \
                np.hypot(*(xy[0] - self.trail[-1])) >= 0.1 else []
            for p in xy[1:]:
                if np.hypot(*(p - (keep[-1] if keep else self.trail[-1]))) >= 0.1:
                    keep.append(p)
            if keep:
                self.trail = np.vstack([self.trail, np.array(keep)])

    def _approach(self, xy: np.ndarray, pose: tuple[float, float, float]) -> float:
        d = math.hypot(xy[0] - pose[0], xy[1] - pose[1])
        if len(self.trail):
            d = min(d, float(np.min(np.hypot(self.trail[:, 0] - xy[0],
                                              self.trail[:, 1] - xy[1]))))
        return d

    # ---- the neighbourhoods ---------------------------------------------------------------
    def groups(self, targets: list[Target], pose: tuple[float, float, float],
               reach: np.ndarray) -> tuple[list[Group], list[Candidate]]:
        """The neighbourhoods of what is unfinished, and a log line (Candidate) for each
        source or block left out of the route and why."""
        cg = self.coarse
        xy = cg.xy
        near_robot = np.hypot(xy[:, 0] - pose[0], xy[:, 1] - pose[1]) <= NEAR_ROBOT_M
        usable = reach & ~near_robot
        out: list[Group] = []
        log: list[Candidate] = []

        def add(key: str, need: str, region: np.ndarray, w: float, at: np.ndarray) -> None:
            if self.arrivals.get(key, 0) >= MAX_ARRIVALS:
                log.append(Candidate((float(at[0]), float(at[1])), f"route:{key}", "abandoned"))
                return
            mask = usable & region
            if not mask.any():
                # only where the robot stands: served there now; no node reachable or none
                # free at all (a disc inside furniture)
                st = ("served" if (reach & region).any() else
                      "unreachable" if region.any() else "in_obstacle")
                log.append(Candidate((float(at[0]), float(at[1])), f"route:{key}", st))
                return
            nodes = members = np.flatnonzero(mask)
            if len(nodes) > GROUP_NODES:
                ang = np.arctan2(xy[nodes, 1] - at[1], xy[nodes, 0] - at[0])
                nodes = nodes[np.argsort(ang)][np.linspace(0, len(nodes) - 1,
                                                           GROUP_NODES).astype(int)]
            out.append(Group(key, need, nodes, w, members))

        for tg in targets:
            key = f"source:{tg.id}"
            if tg.positioned:
                c = tg.xy[0]
                r = np.hypot(xy[:, 0] - c[0], xy[:, 1] - c[1])
                std = float(major_std(inv2(tg.info[0])))
                approached = self._approach(c, pose) <= APPROACH_M
                if approached and std <= TARGET_SIGMA:
                    continue  # finished
                if not approached:
                    add(key, "approach", r <= APPROACH_M, tg.weight, c)
                    continue
                w, v = np.linalg.eigh(inv2(tg.info[0]))
                minor = v[:, 0]
                u = (xy - c[None]) / np.maximum(r, 1e-9)[:, None]
                cosang = np.abs(u @ minor)
                cone = (r >= VIEW_MIN_M) & (r <= VIEW_MAX_M) & \
                    (cosang >= math.cos(math.radians(VIEW_CONE_DEG)))
                add(key, "views", cone, tg.weight, c)
            else:
                conv = self._conversion(tg, usable)
                add(key, "convert", conv >= 0.5, tg.weight, tg.xy[len(tg.xy) // 2])
        # the unheard free space in blocks: once no source is left to serve (the sounds heard
        # come first; most are heard from the start, from up to 15 m)
        todo = ~self.covered
        if todo.any() and not (UNHEARD_LAST and out):
            cells = self.cover_xy[todo]
            blk = np.floor(cells / PATCH_M).astype(np.int64)
            ub, inv, cnt = np.unique(blk, axis=0, return_inverse=True, return_counts=True)
            wu = self.unheard_weight(targets)
            for b in range(len(ub)):
                if cnt[b] < PATCH_MIN_CELLS:
                    continue
                cen = cells[inv.ravel() == b].mean(axis=0)
                disc = np.hypot(xy[:, 0] - cen[0], xy[:, 1] - cen[1]) <= PATCH_REACH_M
                add(f"unheard:{ub[b][0]},{ub[b][1]}", "unheard", disc, wu, cen)
        return out, log

    def _keep_cost(self, goal: tuple[float, float], dist: np.ndarray, groups: list[Group],
                   order: list[int]) -> float | None:
        """The cost of the route when it first drives on to the goal being driven to: the
        distance there, then the route's order through the neighbourhoods the goal does not
        already reach, with their best entry points (an upper bound of the best such route).
        None when the goal is no free node."""
        fine = self.paths.node(*goal)
        if fine < 0 or not np.isfinite(dist[fine]):
            return None
        cg = self.coarse
        gn = int(np.argmin(np.hypot(cg.xy[:, 0] - goal[0], cg.xy[:, 1] - goal[1])))
        rest = [i for i in order if not np.any(groups[i].members == gn)]
        if not rest:
            return float(dist[fine])
        d0 = float(dist[fine]) + cg.dist[gn]
        extra = np.array([gr.weight for gr in groups]) - 1.0
        _, cost = _entry_nodes(rest, d0, cg.dist, [gr.nodes for gr in groups], extra)
        return cost

    def _conversion(self, tg: Target, usable: np.ndarray) -> np.ndarray:
        """Per coarse node: the fraction of a direction-only source's hypotheses that a pass
        through it (PASS_S s of hearing) brings to a position (the source map's rule)."""
        out = np.zeros(len(usable))
        idx = np.flatnonzero(usable)
        if len(idx):
            views = self.coarse.xy[idx][:, None, :]
            _, conv, _ = expected_gain([tg], views, np.full((len(idx), 1), PASS_S), self.model)
            out[idx] = conv / max(tg.weight, 1e-9)
        return out

    # ---- the decision ---------------------------------------------------------------------
    def decide(self, t: float, pose: tuple[float, float, float], sources, reason: str,
               driving_to: tuple[float, float] | None = None) -> Decision:
        t_wall = time.perf_counter()
        t_cpu = time.thread_time()
        if reason == "goal_reached" and self.heading_for is not None:
            self.arrivals[self.heading_for] = self.arrivals.get(self.heading_for, 0) + 1
        targets = self.targets(sources, t)
        g = self.paths
        start = g.nearest_node(pose[0], pose[1])
        dist, _ = g.search(start)
        d0 = dist[self.coarse.fine]
        groups, log = self.groups(targets, pose, np.isfinite(d0))
        if not groups:
            # nothing unfinished: refine as the information-gain explorer does
            self.heading_for = None
            dec = super().decide(t, pose, sources, reason, driving_to)
            dec.candidates = log + dec.candidates
            dec.note = ("route: nothing left to visit, information gain; " + dec.note).rstrip(
                "; ")
            return dec
        self.count += 1
        dec = Decision(t, reason, tuple(float(v) for v in pose))  # type: ignore[arg-type]
        dec.sources = [_source_json(tg) for tg in targets]
        order, nodes, total = solve_route(d0, self.coarse.dist, [gr.nodes for gr in groups],
                                          np.array([gr.weight for gr in groups]))
        route: list[Candidate] = []
        along = 0.0
        prev = None
        for p, (gi, n) in enumerate(zip(order, nodes, strict=True)):
            along += float(d0[n] if prev is None else self.coarse.dist[prev, n])
            prev = n
            gr = groups[gi]
            xy = self.coarse.xy[n]
            route.append(Candidate((float(xy[0]), float(xy[1])),
                                   f"route:{p}:{gr.key}:{gr.need}", path_m=along,
                                   score=-total if p == 0 else None))
        dec.candidates = route + log
        if driving_to is not None:
            keep = self._keep_cost(driving_to, dist, groups, order)
            if keep is not None and keep <= total * (1.0 + KEEP_SLACK) + KEEP_SLACK_M:
                route[0].status = "kept"
                dec.goal = (float(driving_to[0]), float(driving_to[1]))
                dec.kept = True
                dec.note = (f"route of {len(route)} ({total:.1f} m); through the goal being "
                            f"driven to {keep:.1f} m: kept")
                return self._stamp(dec, t_wall, t_cpu)
        chosen, tries = self.plan_first(pose, route)
        if chosen is not None:
            dec.goal, dec.plan = chosen
            k = next(i for i, c in enumerate(route) if c.status == "chosen")
            self.heading_for = groups[order[k]].key
            dec.note = f"route of {len(route)} neighbourhoods, {total:.1f} m"
        else:
            self.heading_for = None
            dec.note = (f"no entry point planned ({len(route)} on the route, {tries} tried): "
                        "the robot waits and decides again")
        return self._stamp(dec, t_wall, t_cpu)

