"""Hardware bridges: lifecycle, framing, emulators."""
