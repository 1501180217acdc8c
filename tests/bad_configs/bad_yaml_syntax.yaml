# expect: -  (YAML syntax error: an unclosed list)
vehicle:
  rudder_limit_deg: [20
sim:
  control_period_s: 0.1
