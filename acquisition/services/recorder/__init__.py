"""The recorder: trials from the bus (and the daemon's journal) into subject workbooks, their
kinematics and C3D files."""
