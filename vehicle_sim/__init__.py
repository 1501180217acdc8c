"""vehicle_sim"""
