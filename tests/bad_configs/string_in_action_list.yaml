# expect: agent.rudder_actions_deg
agent:
  rudder_actions_deg: [-5, left, 5]
