# expect: vehicles
vehicles:
  rudder_limit_deg: 20
