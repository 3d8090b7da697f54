"""The acquisition services, one folder each; a service imports the bus, the tracker and the
protocol, never another service."""
