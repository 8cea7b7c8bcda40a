"""parkpilot.drivers"""
