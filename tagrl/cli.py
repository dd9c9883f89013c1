"""The library's commands: what `tagrl` does without the service (`python -m tagrl.cli`).

    tagrl eval  (--checkpoint PATH | --config PATH) [--policy model|random|sweep|greedy|planner]
                [--episodes N] [--num-envs E] [--greedy] [--set section.key=value ...]
    tagrl reproduce fig4|fig5|fig6|fig7|trajectory|all [--budget-s S] [--repeats K]
                [--out DIR] [--paper] [--quick] [--memory-gb G] [--memory-cap-gb G]
                [--methods M,...] [--ray [ADDRESS]] [--ray-cpus C]
    tagrl plan  --mission M.yaml --out DIR [--checkpoint PATH | --config PATH] [--policy P]
    tagrl mission leeway --mission M.yaml --lkp LAT LON --wind E N --current E N --out RUN.nc
    tagrl mission from-opendrift RUN.nc --mission M.yaml --out ENSEMBLE.npz [--check]

The installed `tagrl` command adds the service's `train` and `serve` to these (`main`'s
`commands`); `tagrl reproduce` starts each of its runs as that command's `tagrl train`
(`tagrl.launch`), so every run is assembled in one place. Errors in the configuration or
arguments exit with code 2 and one line naming the key, before anything is written; a run
that stopped for good exits 1. Results are one JSON line on stdout; progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from tagrl.config import ConfigError, config_from_dict, load_config
from tagrl.errors import CheckpointError, RunError
from tagrl.evaluate import POLICIES, SUITES
from tagrl.log import LEVELS, say, set_level
from tagrl.reproduce.methods import ALL as ALL_METHODS
from tagrl.reproduce.methods import by_names

# A command of another package: adds its subparser (with the shared options as parents).
Command = Callable[[argparse._SubParsersAction, list[argparse.ArgumentParser]], None]


def _eval(args: argparse.Namespace) -> int:
    from tagrl.evaluate import evaluate, evaluate_checkpoint
    from tagrl.rl.checkpoint import load_verified

    if args.suite is not None:
        return _suite(args)
    if len(args.checkpoint or []) > 1:
        raise ConfigError("--checkpoint: one, except with --suite")
    args.checkpoint = args.checkpoint[0] if args.checkpoint else None
    if (args.checkpoint is None) == (args.config is None):
        raise ConfigError("eval: give exactly one of --checkpoint and --config")
    args.episodes = 256 if args.episodes is None else args.episodes
    if args.episodes < 1 or args.num_envs < 1:
        raise ConfigError("--episodes and --num-envs: must be >= 1")
    policy_name = args.policy or ("model" if args.checkpoint else "sweep")
    if policy_name == "model" and args.checkpoint is None:
        raise ConfigError("--policy model: needs --checkpoint")
    t0 = time.perf_counter()
    if policy_name == "model":
        summary = evaluate_checkpoint(args.checkpoint, args.episodes, args.num_envs,
                                      greedy=args.greedy, overrides=args.set)
    else:  # a baseline on the scenario of a checkpoint or a config
        cfg = (config_from_dict(load_verified(args.checkpoint)[0].to_dict(), args.set)
               if args.checkpoint is not None else load_config(args.config, args.set))
        summary = evaluate(cfg, policy_name, args.episodes, args.num_envs)
    print(json.dumps({"policy": policy_name, **summary,
                      "wall_s": round(time.perf_counter() - t0, 3)}), flush=True)
    return 0


def _suite(args: argparse.Namespace) -> int:
    """`tagrl eval --suite NAME`: the trained policies (one --checkpoint per training seed,
    their scenario) and every baseline on the suite's held-out episodes; one JSON line per
    policy, the table as CSV and markdown in --out."""
    from tagrl.evaluate import evaluate_suite, suite_policies
    from tagrl.results.suite import write_episodes, write_suite
    from tagrl.rl.checkpoint import load_verified

    if args.suite not in SUITES:
        raise ConfigError(f"--suite: {args.suite!r} is not one of {', '.join(SUITES)}")
    if not args.checkpoint and args.config is None:
        raise ConfigError("--suite: needs --checkpoint (one per training seed) or --config")
    loaded = [load_verified(path) for path in args.checkpoint or []]
    scenarios = {json.dumps(c.env.__dict__, sort_keys=True, default=list) for c, _ in loaded}
    if len(scenarios) > 1:
        raise ConfigError("--checkpoint: the checkpoints were trained on different scenarios")
    base = loaded[0][0] if loaded else load_config(args.config, [])
    cfg = config_from_dict(base.to_dict(), args.set)
    episodes = SUITES[args.suite] if args.episodes is None else args.episodes
    if episodes < 1:
        raise ConfigError("--episodes: must be >= 1")
    by = tuple(k.strip() for k in args.by.split(",") if k.strip()) if args.by else ()
    runs: dict = {}
    rows = evaluate_suite(cfg, [s for _, s in loaded], episodes,
                          policies=suite_policies(cfg, args.suite), say=say, by=by,
                          episodes_out=runs)
    for row in rows:
        print(json.dumps(row), flush=True)
    if args.out:
        table = write_suite(rows, Path(args.out), args.suite)
        write_episodes(runs, Path(args.out) / f"{args.suite}_episodes.csv")
        say(f"suite: the table is in {table}, every episode in {args.suite}_episodes.csv")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from tagrl.reproduce import claims, dispatch
    from tagrl.reproduce.experiments import EXPERIMENTS
    from tagrl.resources import available_memory_bytes

    if (args.budget_s is not None and args.budget_s <= 0) or args.budget_env_steps < 0 or (
            args.repeats is not None and args.repeats < 1) or args.eval_episodes < 1 or (
            args.ray_cpus <= 0) or (args.memory_cap_gb is not None and args.memory_cap_gb <= 0):
        raise ConfigError("--budget-s, --repeats, --eval-episodes, --ray-cpus, --memory-cap-gb: "
                          "must be positive; --budget-env-steps: must be >= 0")
    configs = Path(args.configs)
    if not (configs / "paper.yaml").is_file() or not (configs / "oc_mappo.yaml").is_file():
        raise ConfigError(f"--configs: {configs} holds no paper.yaml and oc_mappo.yaml (run "
                          "from the repository root, or point --configs at its configs/)")
    if args.checkpoint is not None and args.experiment != "trajectory":
        raise ConfigError("--checkpoint: only for the trajectory experiment")
    names = list(EXPERIMENTS) if args.experiment == "all" else [args.experiment]
    try:
        chosen = by_names(args.methods.split(",")) if args.methods else ALL_METHODS
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    memory = (int(args.memory_gb * 2**30) if args.memory_gb is not None
              else available_memory_bytes())
    written = {}
    started = args.ray is not None and dispatch.connect(args.ray)
    try:
        for name in names:
            written[name] = _experiment(args, name, configs, memory, chosen)
    finally:
        if started:
            import ray

            ray.shutdown()
    if args.experiment == "all":
        claims.write(Path(args.out))
    print(json.dumps(written), flush=True)
    return 0


def _experiment(args: argparse.Namespace, name: str, configs: Path, memory: int,
                chosen: tuple) -> dict[str, Any]:
    from tagrl.reproduce.context import EVERY_ENV_STEPS, HELDOUT_EPISODES, Context
    from tagrl.reproduce.experiments import EXPERIMENTS

    grid = {}
    for item in args.grid:
        key, _, values = item.partition("=")
        try:
            grid[key.strip()] = tuple(int(v) for v in values.split(","))
        except ValueError:
            raise ConfigError(f"--grid: {item!r} is not KEY=INT,INT,...") from None

    out = Path(args.out) / name if args.experiment == "all" else Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ctx = Context(out=out, configs=configs, memory_limit=memory,
                  memory_cap=int((args.memory_cap_gb or 0) * 2**30), grid=grid,
                  eval_episodes=16 if args.quick else args.eval_episodes, quick=args.quick,
                  heldout_episodes=16 if args.quick else HELDOUT_EPISODES,
                  every_env_steps=500 if args.quick else EVERY_ENV_STEPS,
                  paper=args.paper, budget_s=args.budget_s, repeats=args.repeats,
                  budget_env_steps=args.budget_env_steps,
                  say=say, methods=chosen, ray_cpus=args.ray_cpus if args.ray else None,
                  sets=tuple(args.set))
    t0 = time.perf_counter()
    kwargs = {"checkpoint": args.checkpoint} if name == "trajectory" else {}
    return {"summary": str(EXPERIMENTS[name](ctx, **kwargs)),
            "seconds": round(time.perf_counter() - t0, 1)}


def _plan(args: argparse.Namespace) -> int:
    """`tagrl plan`: fly a mission file, write its GeoJSON, CSV and PNG
    (`tagrl.mission.flight`)."""
    from tagrl.mission import load_mission
    from tagrl.mission.flight import fly_mission, progress_printer, write_outputs

    mission = load_mission(args.mission)
    config, state = _world(args)
    policy = args.policy or ("model" if state is not None else "planner")
    say(f"plan: {mission.name}: {policy}, {mission.uavs.count} UAVs, "
        f"{mission.duration_min:g} min")
    result = fly_mission(mission, config, policy, state, progress_printer(say))
    summary = write_outputs(result, Path(args.out))
    say(f"plan: expected probability of detection {summary['expected_pod']:.3f}; "
        f"paths in {Path(args.out) / 'paths.geojson'}")
    print(json.dumps(summary), flush=True)
    return 0


def _world(args: argparse.Namespace) -> tuple[Any, dict | None]:
    """(config, checkpoint state or None): the world a mission is flown in, a checkpoint's
    (`--checkpoint`), a config's (`--config`) or tagrl's defaults."""
    from tagrl.config import Config
    from tagrl.rl.checkpoint import load_verified

    if args.checkpoint is not None and args.config is not None:
        raise ConfigError(f"{args.command}: give at most one of --checkpoint and --config")
    if args.checkpoint is not None:
        return load_verified(args.checkpoint)
    return (load_config(args.config) if args.config else Config()), None


def _mission_leeway(args: argparse.Namespace) -> int:
    """`tagrl mission leeway`: a Leeway run from a last known position, constant wind and
    current, to a netCDF file for `from-opendrift`."""
    from datetime import timedelta

    from tagrl.mission import load_mission
    from tagrl.mission.opendrift import simulate_leeway

    if args.lkp_hours_before < 0:
        raise ConfigError("--lkp-hours-before: must be >= 0 (the object was seen before the "
                          "mission starts)")
    mission = load_mission(args.mission)
    seen = mission.start() - timedelta(hours=args.lkp_hours_before)
    end = mission.start() + timedelta(minutes=mission.duration_min)
    say(f"mission leeway: {args.particles} particles from {args.lkp[0]:.5f}, "
        f"{args.lkp[1]:.5f} at {seen.isoformat()} to the mission's end, {end.isoformat()}")
    t0 = time.perf_counter()
    simulate_leeway(args.out, args.lkp[0], args.lkp[1], seen, end - seen,
                    tuple(args.wind), tuple(args.current),
                    args.object_type, args.particles, args.radius_m, args.time_step_s,
                    args.seed)
    print(json.dumps({"out": args.out, "particles": args.particles,
                      "wall_s": round(time.perf_counter() - t0, 1)}), flush=True)
    return 0


def _mission_from_opendrift(args: argparse.Namespace) -> int:
    """`tagrl mission from-opendrift`: an OpenDrift output file onto the mission's grid, one
    world step apart, as the particle world's ensemble (.npz)."""
    from tagrl.mission import load_mission, mission_world
    from tagrl.mission.opendrift import (ensemble_of, read_trajectories, share_inside,
                                         write_ensemble)

    mission = load_mission(args.mission)
    config, _ = _world(args)
    seconds, lat, lon = read_trajectories(args.run)
    step_s, steps = mission.step_s(config.env.speed), mission.steps(config.env.speed)
    positions = ensemble_of(seconds, lat, lon, mission, steps, step_s)
    write_ensemble(args.out, positions)
    share = share_inside(positions[:, 0], mission)
    say(f"mission from-opendrift: {len(positions)} particles x {steps + 1} steps of "
        f"{step_s:g} s in {args.out}; {share:.0%} inside the area at the start")
    if args.check:  # the ensemble loads as the mission's belief
        mission_world(mission, config.env)
    print(json.dumps({"out": args.out, "particles": len(positions), "steps": steps,
                      "step_s": step_s, "inside_at_start": round(share, 4)}), flush=True)
    return 0


def add_mission(sub: argparse._SubParsersAction) -> None:
    m = sub.add_parser("mission", help="mission files from a drift model (OpenDrift)")
    tools = m.add_subparsers(dest="tool", required=True)
    world = argparse.ArgumentParser(add_help=False)
    world.add_argument("--mission", required=True, help="mission YAML (its area and clock)")
    world.add_argument("--checkpoint", help="checkpoint.pt whose world flies the mission "
                                            "(its UAV speed in cells per step)")
    world.add_argument("--config", help="YAML config, the same (default: tagrl's defaults)")
    lee = tools.add_parser("leeway", parents=[logging_options(), world],
                           help="a Leeway simulation, constant wind and current, no land")
    lee.add_argument("--lkp", type=float, nargs=2, required=True, metavar=("LAT", "LON"),
                     help="the last known position")
    lee.add_argument("--wind", type=float, nargs=2, default=(0.0, 0.0),
                     metavar=("EAST", "NORTH"), help="m/s (10 m wind)")
    lee.add_argument("--current", type=float, nargs=2, default=(0.0, 0.0),
                     metavar=("EAST", "NORTH"), help="m/s (surface current)")
    lee.add_argument("--object-type", type=int, default=1,
                     help="Leeway's object class (1: person in water, unknown state)")
    lee.add_argument("--particles", type=int, default=500)
    lee.add_argument("--radius-m", type=float, default=500.0,
                     help="the seed's spread around the last known position")
    lee.add_argument("--lkp-hours-before", type=float, default=0.0,
                     help="hours before the mission's start that the object was last seen "
                          "(the run goes from then to the mission's end)")
    lee.add_argument("--time-step-s", type=float, default=60.0)
    lee.add_argument("--seed", type=int, default=0)
    lee.add_argument("--out", required=True, help="netCDF file to write")
    lee.set_defaults(func=_mission_leeway)
    conv = tools.add_parser("from-opendrift", parents=[logging_options(), world],
                            help="an OpenDrift output file -> the particle world's .npz")
    conv.add_argument("run", help="OpenDrift output (netCDF: lon, lat [trajectory, time])")
    conv.add_argument("--out", required=True, help=".npz ensemble to write")
    conv.add_argument("--check", action="store_true",
                      help="also build the mission's world from it (its belief.file must "
                           "be --out)")
    conv.set_defaults(func=_mission_from_opendrift)


def add_plan(sub: argparse._SubParsersAction) -> None:
    from tagrl.mission.flight import PLAN_POLICIES

    p = sub.add_parser("plan", help="fly a mission file: GeoJSON paths, a POD curve, a PNG",
                       parents=[logging_options()])
    p.add_argument("--mission", required=True, help="mission YAML (configs/missions/)")
    p.add_argument("--checkpoint", help="checkpoint.pt: its policy and its world")
    p.add_argument("--config", help="YAML config whose world flies a baseline (default: "
                                    "tagrl's defaults)")
    p.add_argument("--policy", choices=PLAN_POLICIES,
                   help="default: model with --checkpoint, else planner")
    p.add_argument("--out", required=True, help="directory for paths.geojson, pod.csv, "
                                                "belief.png, plan.json")
    p.set_defaults(func=_plan)


def logging_options() -> argparse.ArgumentParser:
    """--quiet / --log-level, for every subcommand (a parent parser)."""
    common = argparse.ArgumentParser(add_help=False)
    group = common.add_mutually_exclusive_group()
    group.add_argument("--quiet", action="store_const", const="WARNING", dest="log_level",
                       help="progress off: warnings and errors only")
    group.add_argument("--log-level", choices=LEVELS, default="INFO",
                       help="what goes to stderr (default INFO: progress lines)")
    return common


def overrides(p: argparse.ArgumentParser) -> None:
    """--set section.key=value, repeatable."""
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value (repeatable)")


def build_parser(commands: Sequence[Command] = ()) -> argparse.ArgumentParser:
    """Each of `commands` (the service's), then the library's subcommands."""
    parser = argparse.ArgumentParser(prog="tagrl", description="MAPPO + TAGRL multi-UAV search")
    sub = parser.add_subparsers(dest="command", required=True)
    common = [logging_options()]
    for add in commands:
        add(sub, common)
    ev = sub.add_parser("eval", help="evaluate a checkpoint or a baseline policy", parents=common)
    ev.add_argument("--checkpoint", action="append",
                    help="checkpoint.pt of a run (its config is used); with --suite, one per "
                         "training seed (repeat)")
    ev.add_argument("--config", help="YAML config, for baseline policies without a checkpoint")
    ev.add_argument("--policy", choices=["model", *POLICIES],
                    help="default: model with --checkpoint, sweep with --config")
    suites = ", ".join(f"{name} ({n} episodes)" for name, n in SUITES.items())
    ev.add_argument("--episodes", type=int, help="default 256 (with --suite: the suite's)")
    ev.add_argument("--suite", help=f"one of {suites}: the policies and every baseline "
                                    "(planner included) on the named held-out set")
    ev.add_argument("--out", help="--suite: write the table here as CSV and markdown")
    ev.add_argument("--by", help="--suite: also compare the model with each baseline in "
                                 "thirds of the episodes by what their scenarios drew, e.g. "
                                 "spread,distance (fields: spread, distance, drift)")
    ev.add_argument("--num-envs", type=int, default=64)
    ev.add_argument("--greedy", action="store_true", help="argmax / mean actions")
    overrides(ev)
    ev.set_defaults(func=_eval)

    rep = sub.add_parser("reproduce", help="run one of the paper's experiments (Figs. 4-10)",
                         parents=common)
    rep.add_argument("experiment", choices=["fig4", "fig5", "fig6", "fig7", "trajectory", "all"])
    rep.add_argument("--budget-s", type=float, help="seconds per training run (default: "
                     "the experiment's scaled-down budget)")
    rep.add_argument("--budget-env-steps", type=int, default=0,
                     help="also stop each run at this many env-steps, whichever comes first "
                          "(default 0: the time budget only)")
    rep.add_argument("--repeats", type=int, help="seeds per setting (default: the "
                     "experiment's)")
    rep.add_argument("--out", default="results", help="output directory (CSV, PNG, markdown)")
    rep.add_argument("--paper", action="store_true", help="the paper's budgets, repeats, grids")
    rep.add_argument("--quick", action="store_true", help="a tiny scenario (tests, a first look)")
    rep.add_argument("--memory-cap-gb", type=float,
                     help="attempt every run under this cap on its address space (RLIMIT_AS; "
                          "its memory preflight reads it): a run that does not fit is "
                          "reported as out of memory, measured")
    rep.add_argument("--memory-gb", type=float, help="memory a run may plan (default: what "
                     "is available); larger runs are reported as out of memory, not started")
    rep.add_argument("--eval-episodes", type=int, default=512,
                     help="hidden-target episodes per evaluation")
    rep.add_argument("--checkpoint", help="trajectory: draw this checkpoint's policy instead "
                     "of training one")
    rep.add_argument("--ray", nargs="?", const="auto", metavar="ADDRESS",
                     help="run the independent runs as Ray tasks: on the cluster at ADDRESS, "
                          "else RAY_ADDRESS's, one `ray start` runs here, or a local instance")
    rep.add_argument("--ray-cpus", type=float, default=1.0,
                     help="--ray: CPUs per run (default 1; fractions allowed)")
    rep.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2",
                     help="replace one coordinate's values (fig5: num_envs; fig6: t_max, "
                          "num_envs; fig7: num_uavs), e.g. --grid t_max=500 --grid num_envs=512")
    rep.add_argument("--methods", help="comma-separated, of " + ", ".join(
        m.name for m in ALL_METHODS) + " (default: all)")
    rep.add_argument("--configs", default="configs", help="folder of paper.yaml, oc_mappo.yaml")
    overrides(rep)  # after each experiment's own, for every run (e.g. run.metrics_port)
    rep.set_defaults(func=_reproduce)
    add_plan(sub)
    add_mission(sub)
    return parser


def main(argv: list[str] | None = None, commands: Sequence[Command] = ()) -> int:
    """Run one command line; its exit status."""
    args = build_parser(commands).parse_args(argv)
    set_level(args.log_level or "INFO")
    try:
        return args.func(args)
    except (ConfigError, CheckpointError) as exc:
        print(f"tagrl: error: {exc}", file=sys.stderr)
        return 2
    except RunError as exc:
        print(f"tagrl: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("tagrl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
