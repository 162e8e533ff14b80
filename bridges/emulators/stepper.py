"""One emulated stepper axis: the firmware's trapezoidal ramp, the rotor it drives, its encoder and the
index flag it homes on. :mod:`bridges.emulators.arm` runs four of them.

Positions are in microsteps. ``position`` is the step count the firmware has issued; the rotor follows
it microstep for microstep, except while an injected stall swallows steps (the rotor then stays behind,
and the driver's stall flag goes up where the driver reports stalls). The encoder reads the rotor, as
a shaft encoder does, quantised to its counts. The index flag covers the rotor's negative angles: its
edge is home.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True)
class StepperAxis:
    """The firmware's state of one motor and, for the emulation, its rotor."""

    position: float = 0.0
    """Step count issued [usteps] (reported rounded)."""
    velocity: float = 0.0
    """[usteps/s]."""
    target: int = 0
    """Target of the current move [usteps]."""
    speed: float = 1.0
    """Speed limit of the current move [usteps/s]."""
    accel: float = 1.0
    """Acceleration limit of the current move [usteps/s^2]."""
    rotor: float = 0.0
    """Where the rotor really is [usteps from the index edge]."""
    encoder_zero: float = 0.0
    """Rotor position the encoder reads as 0 [usteps]."""
    slip: float = 0.0
    """Microsteps still to be swallowed by an injected stall."""
    homed: bool = False
    homing_dir: int = 0
    """+-1 while homing (the direction of the seek), 0 otherwise."""
    homing_travel: float = 0.0
    """Distance moved in this homing [usteps]."""
    stall: bool = False
    """The driver's stall flag."""
    step_loss: bool = False
    """Step loss declared on this axis."""

    @property
    def moving(self) -> bool:
        """Turning, homing, or not yet at its target."""
        return self.velocity != 0.0 or self.homing_dir != 0 or self.position != self.target

    def boot(self) -> None:
        """Power-up: step count 0, at rest, not homed; the rotor stays where it is, the encoder reads 0."""
        rotor = self.rotor
        self.__init__()
        self.rotor = self.encoder_zero = rotor

    def ramp(self, dt: float, low: int, high: int, max_accel: float) -> None:
        """One step of the trapezoidal profile towards :attr:`target` at the move's speed and acceleration.

        It accelerates or cruises while one more such step still leaves room to stop at the target, and
        otherwise brakes with the deceleration that stops it there (at most the move's acceleration). It
        brakes harder only where the move's acceleration would carry the motor past its soft limits
        ``low``/``high`` [usteps] (a new target behind a fast motor, or a gentler new move): then as hard
        as that needs, up to ``max_accel`` [usteps/s^2], so the rotor never passes a soft limit.
        """
        d = self.target - self.position
        v = self.velocity
        if d == 0 and v == 0:
            return
        a, dist = self.accel, abs(d)
        direction = (d > 0) - (d < 0)
        toward = v * direction > 0 or v == 0
        a_edge = 0.0
        if v != 0:
            room = abs((high if v > 0 else low) - self.position) - abs(v) * dt
            a_edge = v * v / (2 * room) if room > 0 else math.inf
        if a_edge >= a or not toward:  # stop first: the limit is near, or the target is behind
            v_new = v - math.copysign(min(abs(v), max(a, min(a_edge, max_accel)) * dt), v)
        elif abs(v) > self.speed:  # a new move with a lower speed limit
            v_new = math.copysign(max(self.speed, abs(v) - a * dt), v)
        else:
            v_try = min(abs(v) + a * dt, self.speed)
            if v_try * v_try / (2 * a) <= dist - 0.5 * (abs(v) + v_try) * dt:
                v_new = direction * v_try
            elif v == 0:
                self.position = float(self.target)  # less than a * dt^2 to go
                return
            else:
                v_new = v - math.copysign(min(abs(v), v * v / (2 * dist) * dt), v)
        step = 0.5 * (v + v_new) * dt
        if toward and direction and step * direction >= dist:
            self.position, self.velocity = float(self.target), 0.0
        else:
            self.position += step
            self.velocity = v_new

    def start_homing(self) -> None:
        """Seek the index edge: down while the flag is clear, up while it is set."""
        self.homed = self.stall = self.step_loss = False
        self.slip = self.velocity = self.homing_travel = 0.0
        self.homing_dir = 1 if self.index_flag else -1

    def home_step(self, dt: float, speed: float) -> None:
        """Move towards the index edge at ``speed`` [usteps/s] (below a stepper's pull-in rate, so it starts
        and stops without a ramp)."""
        step = self.homing_dir * speed * dt
        self.position += step
        self.homing_travel += abs(step)
        self.velocity = self.homing_dir * speed

    @property
    def index_flag(self) -> bool:
        """The index sensor: set while the rotor is at a negative angle."""
        return self.rotor < 0.0

    def at_index_edge(self) -> bool:
        """While homing: the flag has changed state. Then the step count and the encoder are zeroed there
        and the axis is homed."""
        if self.index_flag == (self.homing_dir > 0):
            return False
        self.position, self.velocity, self.target = 0.0, 0.0, 0
        self.encoder_zero = self.rotor
        self.homing_dir, self.homed, self.stall, self.step_loss = 0, True, False, False
        return True

    def turn_rotor(self, delta: float, stall_detection: bool) -> None:
        """The rotor follows ``delta`` issued microsteps, less those an injected stall swallows."""
        if delta == 0.0:
            return
        if self.slip > 0.0:
            lost = min(abs(delta), self.slip)
            self.slip -= lost
            self.rotor += delta - math.copysign(lost, delta)
            if stall_detection:
                self.stall = True
        else:
            self.rotor += delta

    def encoder_usteps(self, counts_per_rev: int, usteps_per_rev: int) -> int:
        """The encoder's reading in microsteps (its counts converted); the step count without an encoder."""
        if not counts_per_rev:
            return round(self.position)
        counts = round((self.rotor - self.encoder_zero) * counts_per_rev / usteps_per_rev)
        return round(counts * usteps_per_rev / counts_per_rev)

    def stop(self, accel: float) -> None:
        """Decelerate to a stop at ``accel`` (at least the move's) [usteps/s^2] and hold there; a stop
        short of the target is kept."""
        self.homing_dir = 0
        self.accel = max(self.accel, accel)
        self.speed = max(self.speed, abs(self.velocity))
        v = self.velocity
        if v == 0.0:
            self.target = round(self.position)
            return
        stop = self.position + math.copysign(v * v / (2 * self.accel), v)
        ahead = (self.target - self.position) * v > 0 and abs(self.target - self.position) <= abs(stop - self.position)
        if not ahead:
            self.target = round(stop)
