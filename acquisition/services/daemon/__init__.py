"""The acquisition daemon: one tracker's frames onto the bus and into the journal, the trial book
and the control socket (commands, events, landmarks, subscriber reports)."""
