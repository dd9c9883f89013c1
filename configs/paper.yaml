# The paper's setting (Wei et al., Drones 2024, 8, 536). The paper gives no grid size, sensor
# radius, speed or probabilities: these are tagrl's assumptions (the EnvConfig defaults).
# observe_time is off because the paper's state is (TPM, positions, headings) only.
env:
  height: 64
  width: 64
  num_uavs: 2
  max_steps: 200
  sensor_radius: 3
  p_miss: 0.1
  action_mode: discrete
  observe_time: false
