# Small enough to learn visibly in about two minutes on 2 cores (see README, "Learning").
env:
  height: 32
  width: 32
  num_uavs: 2
  max_steps: 50
  sensor_radius: 3
  p_miss: 0.1
  action_mode: discrete
tagrl:
  num_envs: 64
  num_groups: 5
ppo:
  num_minibatches: 2
train:
  total_env_steps: 200000
  time_budget_s: 120
  seed: 0
  log_every_s: 5
  checkpoint_every: 50
run:
  out_dir: runs/smoke
