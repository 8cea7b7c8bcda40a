"""parkpilot.recording"""
