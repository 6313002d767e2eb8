"""Supervisor: starts the stack from a compose file, restarts by policy, serves an HTTP API."""
