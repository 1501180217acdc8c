# expect: vehicle  (a section with nothing under it is null, not a mapping)
vehicle:
sim:
  control_period_s: 0.1
