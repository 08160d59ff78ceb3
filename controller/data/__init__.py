"""Packaged data files of the controller (arm model, default configuration)."""
