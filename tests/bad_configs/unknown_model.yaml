# expect: vehicle.model
vehicle:
  model: remus
