"""Emulated Elmo servo drives (CiA 402) and Elmo Maestro multi-axis controllers."""
