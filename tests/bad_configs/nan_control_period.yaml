# expect: sim.control_period_s
sim:
  control_period_s: .nan
