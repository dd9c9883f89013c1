# A small scenario that runs in seconds on 2 cores.
env:
  height: 32
  width: 32
  num_uavs: 2
  max_steps: 50
  sensor_radius: 3
  p_miss: 0.1
  action_mode: discrete
  true_target: true
