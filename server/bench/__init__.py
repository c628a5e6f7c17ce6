"""The server's benchmarks, run as ``kneetune bench estop|job|stream|soak``: each starts a private
``kneetune serve`` and prints its figures as JSON (read, never asserted on speed)."""
