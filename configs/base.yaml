# Base settings shared by every preset. Values here only override the defaults in
# distributed_irl/config.py, where every key is documented.
data:
  ucy_dir: data/ucy
  cache_dir: data/cache
  cleaning:
    min_roi_fraction: 0.5
    max_speed_mps: 2.5
    min_duration_s: 6.0
    collision_distance_m: 0.2
seed: 0
