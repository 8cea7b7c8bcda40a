"""parkpilot.control"""
