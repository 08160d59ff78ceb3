"""The CANopen emulation core every emulated device stands on (CiA 301 behaviour, buses, time)."""
