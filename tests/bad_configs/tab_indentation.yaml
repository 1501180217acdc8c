# expect: -  (YAML syntax error: a tab indents the key)
vehicle:
	rudder_limit_deg: 20
