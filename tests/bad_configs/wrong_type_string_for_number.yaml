# expect: vehicle.cruise_speed
vehicle:
  cruise_speed: fast
