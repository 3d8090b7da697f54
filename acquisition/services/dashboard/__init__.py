"""The browser dashboard: the page, its WebSocket feed of angles and status, the control
requests a browser may make, and the saved trials' curves it shows."""
