"""parkpilot.learning"""
