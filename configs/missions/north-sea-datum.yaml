# A person in the water reported west of Den Helder; two UAVs take off from a ship on the
# southern edge of a 16 x 16 km box. The grid (64 x 64 cells of 250 m), the team (2 UAVs, a
# 750 m sensor radius = 3 cells) and the length (33.3 min = 200 steps of 10 s at 25 m/s)
# are configs/search.yaml's world, so its trained policy can fly it:
#   tagrl plan --mission configs/missions/north-sea-datum.yaml \
#       --checkpoint runs/search/checkpoint.pt --out runs/plan-north-sea
# (without --checkpoint the planner flies it in tagrl's default world).
name: north-sea-datum
start_time: "2026-12-22T06:00:00Z"
duration_min: 33.3
area:
  origin: [52.90, 4.30]   # latitude, longitude of the south-west corner
  cell_m: 250
  rows: 64
  cols: 64
uavs:
  count: 2
  speed_mps: 25
  sensor_radius_m: 750
  base: [52.9025, 4.42]   # latitude, longitude; the UAVs head for the datum
belief:
  kind: gaussian
  datum: [52.985, 4.47]   # the last known position
  sigma_m: 2000
