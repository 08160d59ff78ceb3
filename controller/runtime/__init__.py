"""The run loop of `sra-controller run`: cyclic PDO exchange, one control cycle per SYNC."""
