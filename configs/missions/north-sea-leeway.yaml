# A person in the water, last seen at 00:00 UTC within 2 km of 52.945 N, 4.33 E; two UAVs
# take off at 06:00 from a ship on the southern edge of a 16 x 16 km box (configs/search.yaml's
# world: 64 x 64 cells of 250 m, 2 UAVs, a 750 m = 3-cell sensor, 200 steps of 10 s at
# 25 m/s). The belief is OpenDrift's Leeway model (1,000 particles, a person in water of
# unknown state) on a constant wind of 7.2 m/s from the south-west and a 0.29 m/s current to
# the east-north-east, made and converted by:
#   tagrl mission leeway --mission configs/missions/north-sea-leeway.yaml \
#       --lkp 52.945 4.33 --lkp-hours-before 6 --radius-m 2000 --wind 6 4 \
#       --current 0.25 0.15 --particles 1000 --out runs/north-sea-leeway.nc
#   tagrl mission from-opendrift runs/north-sea-leeway.nc \
#       --mission configs/missions/north-sea-leeway.yaml \
#       --out configs/missions/north-sea-leeway.npz --check
# Fly it: tagrl plan --mission configs/missions/north-sea-leeway.yaml \
#     --checkpoint runs/search/checkpoint.pt --out runs/plan-leeway
name: north-sea-leeway
start_time: "2026-12-22T06:00:00Z"
duration_min: 33.3
area:
  origin: [52.90, 4.30]
  cell_m: 250
  rows: 64
  cols: 64
uavs:
  count: 2
  speed_mps: 25
  sensor_radius_m: 750
  base: [52.9025, 4.42]
belief:
  kind: ensemble
  file: north-sea-leeway.npz
