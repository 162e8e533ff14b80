"""Emulated device firmware: each emulator speaks the same bytes as its device and, behind them, steps
the softsim model of the robot (the "lab twin"), so host bridges, controllers and scenes run against the
real wire protocol without hardware.

* :mod:`bridges.emulators.backpack`: the stimulator backpack on a softsim cockroach.

The arm and fish emulators are not written yet.
"""
