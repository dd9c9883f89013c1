# Table 3 of Wei et al., Drones 2024, 8, 536 (TAGRL), with tagrl's assumptions where the paper
# is silent. configs/oc_mappo.yaml is this file with num_groups 1 (the full-episode baseline).
#
# Table 3 values not carried as keys, and how tagrl reads them:
# - "Horizon length 819": the steps collected per env per update, t_max / G. 819 = floor(4096/5),
#   i.e. a long-term t_max of about 4096 with G = 5. tagrl derives this length as
#   ceil(env.max_steps / tagrl.num_groups) (40 here); set env.max_steps: 4096 for 819.
# - "Vector environment numbers 10": the number of worker processes stepping the 256 envs
#   (the introduction speaks of going from 1 to 10 environments/cores). The inline backend
#   steps all envs in one numba kernel; the Ray service spreads the groups over workers.
#
# The paper gives no grid, sensor or motion sizes: env uses tagrl's documented defaults,
# with observe_time off because the paper's state is (TPM, positions, headings) only. Nor does
# it describe its networks: tagrl's TPM encoder is shared by actor and critic by default
# (ppo.shared_encoder; README, "Performance"), each with its own 128-128 MLP and optimiser.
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
  num_groups: 5        # "Environment group number"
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
  out_dir: runs/paper
