"""One module per sub-command; see parkpilot.cli."""
