"""parkpilot.estimation"""
