# Base settings shared by every preset. Values here only override the defaults in
# distributed_irl/config.py, where every key is documented. data.ucy_dir and data.cache_dir keep
# theirs: data/ucy and data/cache in a clone; outside one, the package's UCY files and a per-user cache.
data:
  cleaning:
    min_roi_fraction: 0.5
    max_speed_mps: 2.5
    min_duration_s: 6.0
    collision_distance_m: 0.2
seed: 0
