"""sra-hil: the emulated devices and the harness around them; never imports controller."""
