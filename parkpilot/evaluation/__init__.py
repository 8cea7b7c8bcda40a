"""parkpilot.evaluation"""
