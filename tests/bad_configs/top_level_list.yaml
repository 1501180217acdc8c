# expect: -  (top level must be a mapping of sections)
- vehicle
- sim
