"""The ateams command line."""
