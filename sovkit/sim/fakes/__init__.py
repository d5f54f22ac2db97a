"""Real-time fake devices behind real OS boundaries (ptys, python-can buses, frame sources) and the fake rig."""
