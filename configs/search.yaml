# Issue #16's training scenario: configs/paper.yaml's world (64 x 64 -- our assumption, the
# paper gives no grid size -- 2 UAVs, t_max 200, Table 3's PPO) with a scenario distribution, so that one policy has to search
# missions it has not seen: each env draws, at every reset, its loss point anywhere at least
# 8 cells from the edges, the spread of its Gaussian initial map in [4, 12] cells, and a base
# on the bottom edge from which the UAVs start. The spread is wide because on narrower ones
# ([1, 4]) the sweep already finds the target within 0.01 of the planner, so no policy could
# beat it (docs/results.md, "Room above the sweep"). Evaluate on the held-out suite:
#   tagrl eval --suite held-out --checkpoint runs/search/checkpoint.pt --out runs/search/suite
env:
  height: 64
  width: 64
  num_uavs: 2
  max_steps: 200
  sensor_radius: 3
  p_miss: 0.1
  action_mode: discrete
  observe_time: true   # the task is time-limited: with the time left the state is Markov
  initial_map: gaussian
  target_region: [8, 8, 56, 56]
  sigma_range: [4, 12]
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
  map_scale: max   # the map divided by its max, whose raw peak, about 1/(2 pi sigma^2), is 0.01
                   # at sigma 4, 0.001 at 12, and falls as the search empties the map
  local_view: 15   # each UAV also reads the 15 x 15 cells around it, turned to its heading: the
                   # map encoder sees the map in 8-cell blocks, coarser than the 7-cell sensor
  map_pool: 2      # the encoder reads the map averaged over 2 x 2 blocks (the local view every
                   # cell): its learning the unpooled config's, paired on held-out-2048 (5 seeds
                   # each; docs/results/search/pool2-3072k-2048/against-base.md)
warm_start:            # before PPO, the planner flies 256 episodes (17-21 s here, 2026-12-25) and
  planner_episodes: 256  # the policy clones its decisions for 30 epochs (about 60 s), its critic
  epochs: 30             # their returns; then PPO (docs/results.md)
train:                      # a budget in env-steps, the same policy on every machine (14 to
  total_env_steps: 3072000  # 17 minutes here, 2026-12-24): 300 updates of PPO after the warm
  time_budget_s: 3600       # start's 51,200; the time budget only a guard (1,843,200 before
                            # 2026-12-23: its greedy cells by spread and distance were open)
  seed: 0
run:
  out_dir: runs/search
