"""parkpilot.vehicle"""
