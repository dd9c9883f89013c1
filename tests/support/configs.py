"""The repository's root and the tiny configs: an 8 x 8 world of a second's training."""

from __future__ import annotations

from pathlib import Path


from tagrl.config import Config, load_config


REPO = Path(__file__).resolve().parents[2]


# An 8 x 8 world, a 10-step episode, 8 envs in 2 groups and tiny networks: a run of a few
# updates takes a second. Files add their own keys after these (a later key wins).
TINY = ["env.height=8", "env.width=8", "env.max_steps=10", "env.sensor_radius=2",
        "tagrl.num_envs=8", "tagrl.num_groups=2", "ppo.hidden=16", "ppo.conv_channels=[4]",
        "train.torch_threads=1", "train.time_budget_s=0"]


def tiny(*extra: str) -> list[str]:
    """TINY with `extra` overrides after it."""
    return [*TINY, *extra]


def tiny_config(out_dir: Path, *overrides: str) -> Config:
    """configs/smoke.yaml with `overrides` (a file's tiny() list first) and run.out_dir."""
    return load_config(REPO / "configs" / "smoke.yaml", [*overrides, f"run.out_dir={out_dir}"])


def cli_sets(*pairs: str) -> list[str]:
    """`--set K=V` for each pair."""
    return [a for kv in pairs for a in ("--set", kv)]
