# expect: vehicle.rudder_limt_deg (a typo of rudder_limit_deg)
vehicle:
  rudder_limt_deg: 20
