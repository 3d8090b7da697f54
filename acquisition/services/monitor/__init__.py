"""The live monitor: frames from the bus to joint angles on the bus (posing bodies from any three
markers, live foot strikes)."""
