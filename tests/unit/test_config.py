"""Config: YAML round-trip, overrides, and one clear ValueError naming the field."""

from __future__ import annotations

import dataclasses
import inspect
import time

import pytest
import yaml

from tagrl import config as config_module
from tagrl.config import Config, ConfigError, EnvConfig, env_config_from_dict, load_config
from tagrl.env import SearchVecEnv


@pytest.mark.parametrize("section", [f.type for f in dataclasses.fields(Config)])
def test_defaults_are_valid_and_documented(section):
    Config().validate()
    cls = getattr(config_module, section)
    src = inspect.getsource(cls)
    for name in cls.__dataclass_fields__:
        # every field is followed by its docstring
        assert f"    {name}:" in src
        after = src.split(f"    {name}:", 1)[1].split("\n", 2)[1]
        assert after.strip().startswith('"""'), name


def test_yaml_round_trip(tmp_path):
    cfg = Config(env=EnvConfig(height=17, width=23, start_poses=((1.0, 2.0, 3.0), (4, 5, 6)),
                               target_position=(3.5, 4.5)))
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg.to_dict()))
    assert load_config(path) == cfg


def test_overrides(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("env:\n  height: 10\n")
    cfg = load_config(path, ["env.width=12", "env.p_miss=0.2", "env.action_mode=continuous"])
    assert (cfg.env.height, cfg.env.width, cfg.env.p_miss) == (10, 12, 0.2)
    assert cfg.env.action_mode == "continuous"


@pytest.mark.parametrize(
    ("data", "key"),
    [
        ({"height": -1}, "env.height"),
        ({"width": 0}, "env.width"),
        ({"p_miss": 1.5}, "env.p_miss"),
        ({"p_miss": 0.0}, "env.p_miss"),
        ({"sensor_radius": 100, "height": 8, "width": 8}, "env.sensor_radius"),
        ({"num_uavs": 2, "start_poses": [[1, 1, 0]]}, "env.start_poses"),
        ({"heigth": 8}, "env.heigth"),
        ({"height": "big"}, "env.height"),
        ({"height": 8.5}, "env.height"),
        ({"observe_time": "yes"}, "env.observe_time"),
        ({"action_mode": "teleport"}, "env.action_mode"),
        ({"target_position": [1, 2, 3]}, "env.target_position"),
        ({"target_position": [100, 2]}, "env.target_position"),
        ({"precision": 2.0}, "env.precision"),
        ({"start_region": [5, 0, 1, 1]}, "env.start_region"),
        ({"p_miss": float("nan")}, "env.p_miss"),
    ],
)
def test_bad_values_name_the_field(data, key):
    with pytest.raises(ConfigError) as err:
        env_config_from_dict(data)
    assert str(err.value).startswith(key + ":")
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("ray.mode=async", "ray.mode"),
        ("ray.num_rollout_workers=-1", "ray.num_rollout_workers"),
        ("ray.num_rollout_workers=300", "ray.num_rollout_workers"),  # > tagrl.num_envs
        ("ray.cpus_per_worker=-0.5", "ray.cpus_per_worker"),
        ("ray.learner_num_gpus=-1", "ray.learner_num_gpus"),
        ("ray.placement_strategy=RANDOM", "ray.placement_strategy"),
        ("ray.eval_every_updates=-2", "ray.eval_every_updates"),
        ("ray.eval_episodes=0", "ray.eval_episodes"),
        ("ray.workers=3", "ray.workers"),
    ],
)
def test_bad_ray_values_name_the_field(override, key):
    with pytest.raises(ConfigError) as err:
        load_config("configs/paper.yaml", [override])
    assert str(err.value).startswith(key + ":")


def test_bad_dataclass_reaches_no_kernel():
    with pytest.raises(ValueError, match=r"env\.p_miss"):
        SearchVecEnv(EnvConfig(p_miss=2.0), num_envs=1)


@pytest.mark.parametrize(
    ("text", "overrides", "match"),
    [
        ("envv: {}\n", [], "envv: unknown section"),
        ("- 1\n", [], "top level must be a mapping"),
        ("env: [1]\n", [], "env: must be a mapping"),
        ("env: {height: [\n", [], "invalid YAML"),
        ("", ["env.height"], "expected section.key=value"),
        ("", ["env.nope=1"], "env.nope: unknown key"),
    ],
)
def test_file_errors(tmp_path, text, overrides, match):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(path, overrides)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "nope.yaml")


def test_resumable_fields_are_the_ones_that_leave_the_maths_alone():
    from tagrl.config import resumable_keys

    keys = resumable_keys()
    assert {"train.total_env_steps", "train.time_budget_s", "run.out_dir", "serve.address",
            "serve.max_missions", "serve.mission_idle_s",
            "ray.placement_strategy", "ray.num_rollout_workers", "ray.shared_memory",
            "ray.num_learners", "ray.learner_num_cpus"} <= keys
    assert not {k for k in keys if k.split(".")[0] in ("env", "tagrl", "ppo")}
    assert {"train.seed", "train.tpm_dtype", "ray.mode"}.isdisjoint(keys)
    assert len(keys) == 31  # serve.max_missions, max_missions_per_client, mission_idle_s too


ALIAS_BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{b}: &{b} [*{a}, *{a}, *{a}, *{a}, *{a}, *{a}, *{a}, *{a}, *{a}]\n"
    for a, b in zip("abcdefgh", "bcdefghi", strict=True)) + "env: {height: *i}\n"


@pytest.mark.parametrize("text, says", [
    (ALIAS_BOMB, "aliases (*a) are not allowed"),  # 9^9 items if expanded
    ("env:\n  height: 8\n  height: 9\n", "duplicate key 'height'"),
    ("env: !!python/object/apply:os.system [true]\n", "could not determine a constructor"),
    ("env: " + "[" * 50_000 + "]" * 50_000 + "\n", "nested too deeply"),
])
def test_hostile_yaml_is_one_line_at_once(tmp_path, text, says):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert says in str(err.value) and "\n" not in str(err.value)
    assert time.perf_counter() - t0 < 10 and len(str(err.value)) < 300


def test_oversized_and_non_utf8_files_and_huge_values(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_text("# " + "x" * (1 << 20) + "\n")
    with pytest.raises(ConfigError, match="at most 1 MiB"):
        load_config(big)
    latin = tmp_path / "latin.yaml"
    latin.write_bytes(b"env: {initial_map: \xe9}\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(latin)
    with pytest.raises(ConfigError) as err:  # the value is quoted, cut short
        load_config("configs/smoke.yaml", ["env.height=[" + ", ".join(["7"] * 10_000) + "]"])
    assert len(str(err.value)) < 200
    with pytest.raises(ConfigError, match="aliases"):
        load_config("configs/smoke.yaml", ["env.height=[&a 1, *a]"])
