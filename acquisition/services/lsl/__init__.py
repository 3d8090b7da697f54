"""Lab Streaming Layer outlets for the daemon's frames and the monitor's angles."""
