"""autopilot_bridge"""
