# expect: sensors.position_rate_hz
sensors:
  position_rate_hz: -1.0
