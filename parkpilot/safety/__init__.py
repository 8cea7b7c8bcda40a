"""parkpilot.safety"""
