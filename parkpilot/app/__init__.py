"""parkpilot.app"""
