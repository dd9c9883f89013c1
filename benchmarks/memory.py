"""Peak memory of one update at the paper's scale: TAGRL (G = 5) vs OC-MAPPO (G = 1).

    python -m benchmarks.memory [--envs 256] [--max-steps 200] [--grid 64]

Each case runs in a fresh process: build the trainer, warm up, collect one fragment of
E * ceil(t_max / G) env-steps and run one PPO update (4 epochs). Reported: the buffer's bytes,
the paper's layout for the same steps, the process's RSS after start-up (torch, numba, the
networks) and its peak RSS over the update.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile

from tagrl.log import set_level
from tagrl.rl.schedule import fragment_steps

set_level("WARNING")  # no trainer progress lines between the tables


def one_update(groups: int, dtype: str, envs: int, max_steps: int, grid: int) -> dict:
    from tagrl.config import load_config
    from tagrl.train import Trainer

    out = tempfile.mkdtemp(prefix="tagrl-mem-")
    cfg = load_config("configs/paper.yaml", [
        f"tagrl.num_groups={groups}", f"tagrl.num_envs={envs}", f"env.max_steps={max_steps}",
        f"env.height={grid}", f"env.width={grid}", f"train.tpm_dtype={dtype}",
        "train.total_env_steps=1", "train.time_budget_s=0", f"run.out_dir={out}",
    ])
    trainer = Trainer(cfg)
    start_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    summary = trainer.run()
    return {"groups": groups, "dtype": dtype, "start_rss": start_rss, **summary}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--grid", type=int, default=64)
    parser.add_argument("--child", nargs=2, metavar=("GROUPS", "DTYPE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        groups, dtype = args.child
        print(json.dumps(one_update(int(groups), dtype, args.envs, args.max_steps, args.grid)))
        return
    mib = 2**20
    print(f"one update, E = {args.envs}, t_max = {args.max_steps}, {args.grid}x{args.grid}, "
          "2 UAVs, 4 epochs, 4 minibatches")
    print("| method | TPM dtype | steps/env | buffer MiB | paper layout MiB | start RSS MiB "
          "| peak RSS MiB | wall s |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for groups, dtype in [(5, "float32"), (1, "float32"), (5, "float16"), (1, "float16")]:
        run = subprocess.run(
            [sys.executable, "-m", "benchmarks.memory", "--envs", str(args.envs),
             "--max-steps", str(args.max_steps), "--grid", str(args.grid),
             "--child", str(groups), dtype],
            capture_output=True, text=True, check=True,
        )
        r = json.loads(run.stdout.strip().splitlines()[-1])
        name = "TAGRL G=5" if groups == 5 else "OC-MAPPO G=1"
        steps = fragment_steps(args.max_steps, groups)
        print(f"| {name} | {dtype} | {steps} | {r['buffer_bytes'] / mib:,.0f} "
              f"| {r['paper_layout_bytes'] / mib:,.0f} | {r['start_rss'] / mib:,.0f} "
              f"| {r['peak_rss_bytes'] / mib:,.0f} | {r['wall_s']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
