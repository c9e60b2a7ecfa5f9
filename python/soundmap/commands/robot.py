"""``soundmap robot``: maps, planning and particle-filter localization (paper IV-A, IV-B)."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from soundmap.errors import InputError

MAP_HELP = ("map: a ROS map_server YAML (image PGM/PNG, resolution m/px, origin [x, y, 0], negate, "
            "occupied_thresh, free_thresh) or a shipped name (paper_room: the paper's 10 x 18 m "
            "room, 190 x 115 px at 0.1 m, room x in [-9, 9], y in [-5, 5]). Default paper_room.")

EPILOG = """\
examples:
  soundmap robot demo --out out/robot
  soundmap robot plan --start -7,-3.5,0 --goal 5,0.5 --goal 0,3 --out out/plan
  soundmap robot localize --poses out/plan/poses.csv --out out/loc [--global]

files written:
  trajectory.csv  t,x,y,theta,v,omega,kappa (s, m, rad, m/s, rad/s, 1/m) at planning.rate_hz
  poses.csv       t,x,y,theta (a soundmap poses file, e.g. for `soundmap sim`)
  estimates.csv   t,x,y,theta,cov_xx,cov_yy,cov_tt,true_x,true_y,true_theta,particles
  *.png           map, planned path, true and estimated poses
  summary.json    the measured numbers (RMSE, lengths, speeds)
  all of them only when the whole command succeeded. --out DIR must be new or empty; --force
  replaces only soundmap's own files in it (the ones the command writes and the ones listed in
  DIR/.soundmap-output.json) and keeps everything else; the inputs are never written over.
Defaults are the paper's: robot radius 0.3 m, subgoals 5 m, 0.4 m/s mean, 1.1 m/s and 1.3 rad/s
max, >= 1000 particles; override them with --config (sections [planning], [localization]).
"""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "robot", help="plan, simulate and localize the robot on a grid map",
        description="The robot of paper IV-A/IV-B: A* + OMPL global paths, curvature-polynomial "
        "trajectories, MRPT particle-filter localization from simulated odometry and laser.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    rs = p.add_subparsers(dest="robot_command", metavar="ACTION")

    from soundmap.commands.run import allow_negative_values
    from soundmap.outputs import add_output_arguments

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("--map", default="paper_room", help=MAP_HELP)
        q.add_argument("--config", help="TOML/YAML/JSON config overriding the paper's defaults")
        add_output_arguments(q)
        allow_negative_values(q)

    q = rs.add_parser("plan", help="plan a trajectory through goals",
                      description="Plan from --start through every --goal in order; writes "
                      "trajectory.csv, poses.csv, plan.png, summary.json.",
                      epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    common(q)
    q.add_argument("--start", required=True, help="x,y,theta (m, m, rad) in the map frame")
    q.add_argument("--goal", action="append", required=True,
                   help="x,y (m); repeat for several goals")
    q.set_defaults(func=run_plan)

    q = rs.add_parser("localize", help="simulate sensors along poses and localize",
                      description="Simulate odometry (noise per step: localization.odom_std_xy, "
                      "odom_std_phi_deg) and laser scans along the true poses (CSV t,x,y,theta), "
                      "run the particle filter, write estimates.csv, localize.png, summary.json.",
                      epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    common(q)
    q.add_argument("--poses", required=True, type=Path, help="true poses CSV t,x,y,theta")
    q.add_argument("--global", dest="global_", action="store_true",
                   help="start from a uniform prior over free space (global localization) instead "
                   "of tracking from the first true pose")
    q.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    q.set_defaults(func=run_localize)

    q = rs.add_parser("demo", help="plan a tour of the paper room, drive it, localize, plot",
                      description="Plan a tour of the built-in paper room, simulate the sensors, "
                      "localize with the particle filter and write demo.png + CSVs.",
                      epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    common(q)
    q.add_argument("--global", dest="global_", action="store_true",
                   help="global localization (uniform prior) instead of tracking")
    q.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    q.set_defaults(func=run_demo)
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError as e:
        raise InputError(f"{what} must be {n} comma-separated numbers, got {text!r}") from e
    if len(vals) != n:
        raise InputError(f"{what} must be {n} comma-separated numbers, got {text!r}")
    return vals


def _setup(args: argparse.Namespace):
    from soundmap.config import Config
    from soundmap.robot.maps import load_map

    cfg = Config.load(args.config) if args.config else Config()
    return cfg, load_map(args.map)


def _output(args: argparse.Namespace, will_write: tuple[str, ...], *inputs):
    """The command's output folder (soundmap.outputs): the map and config are inputs too."""
    from soundmap.outputs import OutputFolder, map_inputs

    return OutputFolder(args.out, force=args.force,
                        inputs=[*map_inputs(args.map), args.config, *inputs],
                        will_write=will_write, command=f"soundmap robot {args.robot_command}")


def _plan(args, cfg, m, start, goals, out: Path):
    from soundmap.robot import plan_trajectory
    from soundmap.robot.plot import plot_drive

    tr = plan_trajectory(m, start, goals, cfg.planning)
    tr.write_csv(out / "trajectory.csv")
    from soundmap.io.poses import write_poses

    write_poses(out / "poses.csv", tr.poses())
    summary = {
        "length_m": tr.length, "grid_path_length_m": tr.grid_path_length,
        "length_ratio": tr.length / tr.grid_path_length if tr.grid_path_length else 1.0,
        "duration_s": tr.duration, "mean_speed": tr.mean_speed, "max_speed": float(tr.v.max()),
        "max_abs_omega": float(np.abs(tr.omega).max()),
        "max_abs_kappa": float(np.abs(tr.kappa).max()),
        "max_kappa_jump": float(np.abs(np.diff(tr.kappa)).max()),
        "subgoals": len(tr.subgoals),
    }
    return tr, summary, plot_drive


def _localize(args, cfg, m, poses, global_, out: Path):
    from soundmap.robot import ParticleFilterLocalizer, pose_errors, simulate_sensors

    data = simulate_sensors(m, poses, cfg.localization, seed=args.seed)
    loc = ParticleFilterLocalizer(m, cfg.localization)
    est = loc.run(data, start=None if global_ else data.truth[0])
    pos, head = pose_errors(est[1:], data.truth[1:])
    travelled = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(data.truth[:, :2], axis=0),
                                                              axis=1))])[1:]
    bad = np.flatnonzero((pos > 0.1) | (head > np.deg2rad(3)))
    converged_at = 0.0 if len(bad) == 0 else (
        float(travelled[bad[-1] + 1]) if bad[-1] + 1 < len(travelled) else float("nan"))
    with (out / "estimates.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "x", "y", "theta", "cov_xx", "cov_yy", "cov_tt", "true_x", "true_y",
                    "true_theta", "particles", "health"])
        for e, tru in zip(est, data.truth, strict=True):
            w.writerow([f"{e.t:.3f}", *(f"{v:.5f}" for v in e.mean),
                        *(f"{e.cov[i, i]:.3e}" for i in range(3)), *(f"{v:.5f}" for v in tru),
                        e.particles, e.health])
    summary = {
        "steps": len(est) - 1, "duration_s": float(data.t[-1] - data.t[0]),
        "position_rmse_m": float(np.sqrt((pos**2).mean())),
        "heading_rmse_deg": float(np.degrees(np.sqrt((head**2).mean()))),
        "position_rmse_after_convergence_m": float(np.sqrt((pos[bad[-1] + 1:] ** 2).mean()))
        if len(bad) and bad[-1] + 1 < len(pos) else float(np.sqrt((pos**2).mean())),
        "converged_after_m": converged_at, "global": bool(global_),
        "min_particles": int(min(e.particles for e in est[1:])),
        # Localization health per step (tracking, uncertain, lost, ambiguous): steps in each.
        "health_steps": {h: sum(e.health == h for e in est[1:])
                         for h in ("tracking", "uncertain", "lost", "ambiguous")},
    }
    return data, np.array([e.mean for e in est]), summary


def run_plan(args: argparse.Namespace) -> int:
    start = _floats(args.start, 3, "--start")
    goals = [_floats(g, 2, "--goal") for g in args.goal]
    with _output(args, ("trajectory.csv", "poses.csv", "plan.png", "summary.json")) as out:
        cfg, m = _setup(args)
        tr, summary, plot_drive = _plan(args, cfg, m, start, goals, out)
        plot_drive(out / "plan.png", m, trajectory=tr, title="planned trajectory")
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    print(f"wrote {args.out}/trajectory.csv, poses.csv, plan.png")
    return 0


def run_localize(args: argparse.Namespace) -> int:
    from soundmap.io.poses import read_poses
    from soundmap.robot.plot import plot_drive

    with _output(args, ("estimates.csv", "localize.png", "summary.json"), args.poses) as out:
        cfg, m = _setup(args)
        poses = read_poses(args.poses)
        data, est, summary = _localize(args, cfg, m, poses, args.global_, out)
        plot_drive(out / "localize.png", m, truth=data.truth, estimate=est,
                   title=f"localization: RMSE {100 * summary['position_rmse_m']:.1f} cm, "
                         f"{summary['heading_rmse_deg']:.2f} deg")
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    print(f"wrote {args.out}/estimates.csv, localize.png, summary.json")
    return 0


def run_demo(args: argparse.Namespace) -> int:
    from soundmap.robot.plot import plot_drive

    start = [-7.0, -3.5, 0.0]
    goals = [[-1.5, -2.5], [5.0, 0.5], [0.0, 3.0], [-7.0, 3.0]]
    files = ("trajectory.csv", "poses.csv", "estimates.csv", "demo.png", "summary.json")
    with _output(args, files) as out:
        cfg, m = _setup(args)
        tr, plan_summary, _ = _plan(args, cfg, m, start, goals, out)
        data, est, loc_summary = _localize(args, cfg, m, tr.poses(), args.global_, out)
        plot_drive(out / "demo.png", m, trajectory=tr, truth=data.truth, estimate=est,
                   title=f"paper room tour: {tr.length:.1f} m at {tr.mean_speed:.2f} m/s, "
                         f"PF RMSE {100 * loc_summary['position_rmse_m']:.1f} cm / "
                         f"{loc_summary['heading_rmse_deg']:.2f} deg")
        summary = {"plan": plan_summary, "localization": loc_summary}
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    print(f"wrote {args.out / 'demo.png'} ({', '.join(files)} in {args.out}/)")
    return 0
