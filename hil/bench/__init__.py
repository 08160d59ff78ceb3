"""The bench: emulated arm + plant + controller process, recorded (docs/harness.md)."""
