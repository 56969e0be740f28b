"""The real-time station: the 30 Hz control loop on its own thread, the chunk broker, the recorder,
the operator mailbox and sessions, snapshots, loop settings and metrics. It builds on
``server.core`` and the robot adapters; it never imports the lab service or the CLI."""
