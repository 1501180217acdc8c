# expect: agent.rudder_actions_deg
agent:
  rudder_actions_deg: [-5, 0, 0, 5]
