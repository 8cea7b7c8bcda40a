"""Drawing shared by the app, the CLI and reports (no pygame here: OpenCV into numpy images)."""
