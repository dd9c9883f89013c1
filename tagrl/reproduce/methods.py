"""The methods an experiment compares: TAGRL, OC-MAPPO and OC-MAPPO's two matched controls.

TAGRL with E envs in G groups trains on E·T/G env-steps per update; OC-MAPPO with E envs on
E·T. So a TAGRL edge within a time budget may come from more updates per second rather than
from the time offsets. The controls separate the two:

    OC-MAPPO-matched-samples   OC-MAPPO with E/G envs: TAGRL's env-steps and buffer per update
    OC-MAPPO-matched-updates   OC-MAPPO with G x the minibatches per epoch: TAGRL's gradient
                               steps per env-step collected

Each method is a config file under configs/ and the overrides it derives from the TAGRL
config of the experiment's cell (its E, G and minibatches).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from tagrl.config import Config


@dataclass(frozen=True)
class Method:
    name: str  # as in the CSVs, tables and plots
    file: str  # under the configs folder
    derive: Callable[[Config], tuple[str, ...]]  # extra overrides, from the cell's TAGRL config
    doc: str


def _none(_: Config) -> tuple[str, ...]:
    return ()


def _matched_samples(tagrl: Config) -> tuple[str, ...]:
    t = tagrl.tagrl
    return (f"tagrl.num_envs={max(1, round(t.num_envs / t.num_groups))}",)


def _matched_updates(tagrl: Config) -> tuple[str, ...]:
    return (f"ppo.num_minibatches={tagrl.tagrl.num_groups * tagrl.ppo.num_minibatches}",)


TAGRL = Method("TAGRL", "paper.yaml", _none, "E envs in G groups (configs/paper.yaml)")
OC_MAPPO = Method("OC-MAPPO", "oc_mappo.yaml", _none, "E envs, whole episodes (G = 1)")
MATCHED_SAMPLES = Method("OC-MAPPO-matched-samples", "oc_mappo.yaml", _matched_samples,
                         "OC-MAPPO with E/G envs: TAGRL's env-steps and memory per update")
MATCHED_UPDATES = Method("OC-MAPPO-matched-updates", "oc_mappo.yaml", _matched_updates,
                         "OC-MAPPO with G x the minibatches: TAGRL's gradient steps per sample")
ALL = (TAGRL, OC_MAPPO, MATCHED_SAMPLES, MATCHED_UPDATES)
CONTROLS = (OC_MAPPO, MATCHED_SAMPLES, MATCHED_UPDATES)  # what TAGRL is compared against
BY_NAME = {m.name: m for m in ALL}


def by_names(names: Sequence[str]) -> tuple[Method, ...]:
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        raise ValueError(f"--methods: {', '.join(unknown)} not among {', '.join(BY_NAME)}")
    return tuple(BY_NAME[n] for n in names)
