"""Emulated device firmware: each emulator speaks the same bytes as its device and, behind them, steps
the softsim model of the robot (the "lab twin"), so host bridges, controllers and scenes run against the
real wire protocol without hardware.

* :mod:`bridges.emulators.arm`: the tendon arm's stepper controller on a softsim arm (motor model:
  :mod:`bridges.emulators.stepper`), sending the tip's pose as a camera tracker would.
* :mod:`bridges.emulators.fish`: the fish's STM32 on a softsim fish, with its JY901B IMU.
* :mod:`bridges.emulators.backpack`: the stimulator backpack on a softsim cockroach.
"""
