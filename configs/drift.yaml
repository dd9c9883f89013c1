# Issue #35's world: configs/search.yaml's scenario distribution and PPO, with a target that
# drifts. The belief is 4,096 particles per env (env.motion: particles; docs/algorithm.md, "The
# particle world"): each env draws at every reset a loss point at least 8 cells from the edges,
# a spread in [4, 12] cells, a current of up to 0.05 cells/step and a wind of up to 6
# (leeway 0.03 downwind, 0.01 crosswind, with noise and a jibe), so the probability mass
# slides up to about 40 cells over an episode. The IAMSAR patterns (expanding square,
# sector, parallel track, creeping line), flown drift-compensated, join the baselines on:
#   tagrl eval --suite drift-held-out --checkpoint runs/drift/checkpoint.pt --out runs/drift/suite
# Training stops at a number of env-steps, not at a time, so every machine learns the same
# policy from a seed (about 10 minutes here, 2026-12-22; the time budget is only a guard).
env:
  height: 64
  width: 64
  num_uavs: 2
  max_steps: 200
  sensor_radius: 3
  p_miss: 0.1
  action_mode: discrete
  observe_time: true
  motion: particles
  particles: 4096
  initial_map: gaussian
  target_region: [8, 8, 56, 56]
  sigma_range: [4, 12]
  current_range: [0.0, 0.05]
  wind_range: [0.0, 6.0]
  leeway: [0.03, 0.01, 0.25, 0.01]
  start_mode: base
tagrl:
  num_envs: 256
  num_groups: 5
ppo:
  gamma: 0.99
  lam: 0.95
  epochs: 4
  actor_lr: 0.0003
  critic_lr: 0.001
  value_coef: 0.05
  entropy_coef: 0.005
  clip: 0.2
  hidden: 128
  map_scale: max
  local_view: 15
warm_start:             # before PPO, the planner (which predicts the particle belief exactly)
  planner_episodes: 256   # flies 256 episodes and the policy clones its decisions for 30
  epochs: 30              # epochs, its critic their returns
train:
  total_env_steps: 1228800  # 120 updates of PPO after the warm start's 51,200
  time_budget_s: 1800
  seed: 0
run:
  out_dir: runs/drift
