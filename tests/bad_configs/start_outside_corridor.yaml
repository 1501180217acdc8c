# expect: episode.start_offset_max_m
episode:
  start_offset_max_m: 50
  corridor_m: 40
