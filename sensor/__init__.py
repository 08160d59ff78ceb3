"""Emulated six-axis force/torque sensor."""
