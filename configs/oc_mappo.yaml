# OC-MAPPO, the full-episode baseline: configs/paper.yaml (Table 3 of the TAGRL paper and its
# notes) with one group, so every update collects whole t_max-step episodes from all 256 envs.
# Everything else is identical; tests/unit/test_train.py checks that.
env:
  height: 64
  width: 64
  num_uavs: 2
  max_steps: 200
  sensor_radius: 3
  p_miss: 0.1
  action_mode: discrete
  observe_time: false
tagrl:
  num_envs: 256        # "Environment number"
  num_groups: 1        # OC-MAPPO: whole episodes, no time offsets
ppo:
  gamma: 0.99          # "γ"
  lam: 0.95            # "GAE lambda parameter"
  epochs: 4            # "Update epochs"
  actor_lr: 0.0003     # "Learning rate 0.0003" (actor)
  critic_lr: 0.001     # "Learning rate 0.001" (critic)
  value_coef: 0.05     # "Value loss coefficient"
  entropy_coef: 0.005  # "Entropy coefficient"
  clip: 0.2            # "Eps clip"
  hidden: 128          # "Hidden size"
train:
  total_env_steps: 5000000
  time_budget_s: 300   # the paper compares methods over 300 s runs (Fig. 6)
  seed: 0
run:
  out_dir: runs/oc_mappo
