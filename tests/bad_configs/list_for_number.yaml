# expect: vehicle.rudder_limit_deg
vehicle:
  rudder_limit_deg: [10, 20]
