# expect: path.waypoints
path:
  task: waypoints
  waypoints: [[0, 0, 0], [100, 0, 0]]
