"""parkpilot.sim"""
