"""The live view of a CANopen bus: decoded state (`state`), its text screen (`render`) and
the fault-command language of a bench prompt (`commands`). `hil monitor` puts them on a bus.
"""
