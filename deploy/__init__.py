"""Deployment: zenoh configs, team files and service units (data, not code)."""
