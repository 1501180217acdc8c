# expect: vehicle.rudder_limit_deg  (set twice: which one did the author mean?)
vehicle:
  rudder_limit_deg: 0
  rudder_limit_deg: 20
