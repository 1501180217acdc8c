# expect: link.control_period_s
link:
  control_period_s: 0
