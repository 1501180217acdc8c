# expect: path.waypoints
path:
  task: waypoints
  waypoints: [[10, 5], [10, 5], [10, 5]]
