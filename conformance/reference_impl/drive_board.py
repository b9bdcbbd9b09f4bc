"""Reference drive board (PROTOCOL.md §5): two wheels, odometry, modes, watchdog, E-stop.

Owns: control mode (boots in position mode), servo per wheel, wheel speeds, encoders and the
firmware odometry (differential drive from parameters 4 and 5), BD position moves that run over
time, the communication watchdog (parameter 30), E-stop and bumpers, drive parameters (XL/XB,
persisted by XD). Motion integrates exactly between calls: speeds are constant in between.
"""
from __future__ import annotations

import math

from .board import FAIL, OK, BoardModel, Flagged, onoff

POSITION, VELOCITY = "position", "velocity"
COUNTS_PER_REV = 4096   # encoder resolution: not in the manual, a reference choice
MOVE_SPEED = 400        # mm/s of a BD move: not in the manual, a reference choice
PER_DEGREE = {"deg": 1, "0.1 deg": 10, "0.01 deg": 100}  # the units angle fields are declared in


class DriveBoard(BoardModel):
    board = "drive"

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.params = self.load_parameters()
        self.mode = POSITION
        self.servo = [False, False]
        self.speed = [0.0, 0.0]          # commanded wheel speeds, mm/s
        self.travel = [0.0, 0.0]         # wheel travel since power on, mm
        self.x, self.y, self.theta = 0.0, 0.0, math.pi / 2  # §5: power on X=0, Y=0, theta=90.0
        self.estop = False
        self.bumpers = 0                  # bit n-1 = bumper n
        self.errors = [0, 0]
        self.move_left = None             # remaining travel of a BD move (mm, per wheel sign)
        self.watchdog_fired = False
        self.pe_mask, self.charging_relay = 0, False  # drive PE (§8)

    # --- time --------------------------------------------------------------------------------

    def advance(self, now):
        dt = now - self.now
        if dt <= 0:
            return
        t = self.now
        # The watchdog cuts the motion at exactly last_command + timeout, mid-interval.
        timeout = self.params.get(30, 2000) / 1000
        deadline = self.last_command_at + timeout
        if (self.moving() and self.move_left is None and timeout > 0
                and "watchdog-never-fires" not in self.faults and deadline < now):
            self._integrate(max(0.0, deadline - t))
            self.stop()
            self.watchdog_fired = True
            t = max(t, deadline)
        if self.move_left is not None:
            span = now - t
            v = max(abs(self.speed[0]), abs(self.speed[1])) or 1.0
            needed = self.move_left / v
            if needed <= span:
                self._integrate(needed)
                self.stop()
            else:
                self._integrate(span)
                self.move_left -= v * span
        else:
            self._integrate(now - t)
        self.now = now

    def _integrate(self, dt):
        if dt <= 0 or not self.moving():
            return
        vl, vr = self.speed
        sep = self.params.get(5, 438)
        dl, dr = vl * dt, vr * dt
        self.travel[0] += dl
        self.travel[1] += dr
        d = (dl + dr) / 2
        dth = (dr - dl) / sep
        if abs(dth) < 1e-12:
            self.x += d * math.cos(self.theta)
            self.y += d * math.sin(self.theta)
        else:
            r = d / dth
            self.x += r * (math.sin(self.theta + dth) - math.sin(self.theta))
            self.y -= r * (math.cos(self.theta + dth) - math.cos(self.theta))
        self.theta += dth

    def moving(self):
        return self.speed[0] != 0 or self.speed[1] != 0

    def stop(self):
        self.speed = [0.0, 0.0]
        self.move_left = None

    def can_move(self):
        return all(self.servo) and not self.estop

    # --- §5 commands -------------------------------------------------------------------------

    def status_byte(self, wheel):
        base = self.profile.get("drive", "aa_idle_status", 0x2C)
        bits = base
        if self.servo[wheel]:
            bits |= 0x01
        if self.speed[wheel]:
            bits |= 0x02
        if self.errors[wheel]:
            bits |= 0x10
        return bits & 0xFF

    def direction(self):
        vl, vr = self.speed
        if vl > 0 and vr > 0:
            return 1
        if vl < 0 and vr < 0:
            return 2
        if vl > vr:
            return 3
        return 0

    def cmd_AA(self, f, now):
        idle_err = self.profile.setting("drive.aa_idle_error")  # §8: 0x30 by default [host]
        return {"left_status": self.status_byte(0), "left_error": self.errors[0] or idle_err,
                "right_status": self.status_byte(1), "right_error": self.errors[1] or idle_err,
                "bumpers_8_5": (self.bumpers >> 4) & 0xF, "bumpers_4_1": self.bumpers & 0xF,
                "estop": int(self.estop), "direction": self.direction()}

    def encoder(self, wheel):
        return int(round(self.travel[wheel] * COUNTS_PER_REV / (math.pi * self.params.get(4, 203))))

    def cmd_AC0(self, f, now):
        return {"left": _wrap(self.encoder(0), 0), "right": _wrap(self.encoder(1), 0)}

    def heading_deg(self):
        return math.degrees(self.theta) % 360.0

    def _in_unit(self, code, name, degrees, turn=False):
        """`degrees` in the unit the profile's declaration of CODE gives field NAME (§8: AC1 θ and
        the BV heading are 0.1° by default, degrees / 0.01° in the manual's reading)."""
        reply = self.grammar.lookup(code, "drive").reply
        f = next(x for x in getattr(reply, "fields", None) or reply.payload.fields if x.name == name)
        per = PER_DEGREE[f.unit]
        if turn:  # a heading word wraps at one turn
            return int(round(degrees * per)) % (360 * per)
        decimals = getattr(f, "decimals", 0)
        return round(degrees * per, decimals) if decimals else int(round(degrees * per))

    def cmd_AC1(self, f, now):
        return {"x": _wrap(round(self.x, 1), 1), "y": _wrap(round(self.y, 1), 1),
                "theta": self._in_unit("AC1", "theta", self.heading_deg())}

    def cmd_CX(self, f, now):
        if any(self.servo):
            return FAIL  # §5: only with servo off
        self.x, self.y = f["x"] / 10, f["y"] / 10
        self.theta = math.radians(f["theta"] / 10)
        return {}

    def cmd_BD(self, f, now):
        if not self.can_move() or self.mode != POSITION:
            return FAIL
        data = f["data"]
        if f["type"] == 0:
            v = MOVE_SPEED if data >= 0 else -MOVE_SPEED
            self.speed = [float(v), float(v)]
            self.move_left = abs(data) / 10  # 0.1 mm
        elif f["type"] == 2:
            sep = self.params.get(5, 438)
            arc = math.radians(abs(data) / 100) * sep / 2  # 0.01 deg, each wheel's arc
            v = MOVE_SPEED if data >= 0 else -MOVE_SPEED
            self.speed = [float(-v), float(v)]  # positive angle turns left (counter-clockwise)
            self.move_left = arc
        else:
            return FAIL  # type 1 is unclear in the manual [?]
        if self.move_left == 0:
            self.stop()
        return {}

    def _velocity(self, f, mode):
        if self.estop or not all(self.servo):
            return FAIL
        if self.mode == mode:
            self.move_left = None
            self.speed = [float(f["left"]), float(f["right"])]
            self.watchdog_fired = False
        return {}  # in the other mode: accepted and moves nothing (§5, field)

    def cmd_BE(self, f, now):
        return self._velocity(f, VELOCITY)

    def cmd_BH(self, f, now):
        return self._velocity(f, POSITION)

    def cmd_BV(self, f, now):
        if self.estop and self.grammar.lookup("BV", "drive").reply.estop == "short":
            return FAIL  # 02 32 03 31: the E-stop reply of a real board [field], not a short reply
        if all(self.servo) and self.mode == VELOCITY and not self.estop:
            self.move_left = None
            self.speed = [float(f["left"]), float(f["right"])]
        heading = self._in_unit("BV", "heading", self.heading_deg(), turn=True)
        state = [int(round(self.x)), int(round(self.y)), heading, self.bumpers & 0xFF, int(self.estop)]
        return Flagged(FAIL, state) if self.estop else state  # the 16-byte E-stop form [host]

    def cmd_PE(self, f, now):
        # §8: the vendor's drive driver sends PE255 (charging relay on) and PE127 (off); the
        # other bits' meaning is unknown, so the reference keeps the mask and reads bit 7.
        self.pe_mask = f["mask"]
        self.charging_relay = bool(f["mask"] & 0x80)
        return {}

    def cmd_CG(self, f, now):
        self.errors = [0, 0]
        return {}

    def cmd_DB(self, f, now):
        self.servo = [bool(f["left"]), bool(f["right"])]
        if not all(self.servo):
            self.stop()
        return {}

    def cmd_CZ(self, f, now):  # mixed modes never get here: the grammar's constraint refuses them
        self.stop()
        self.mode = VELOCITY if f["left_mode"] == 1 else POSITION
        return {}

    def cmd_XL(self, f, now):
        return {"value": self.params[f["id"]]}

    def cmd_XB(self, f, now):
        self.params[f["id"]] = f["value"]
        return {}

    def cmd_XD(self, f, now):
        if any(self.servo):
            return FAIL  # refused while servo is on
        self.save_parameters({"parameters": self.params})
        return {}  # FLAG 0x34, the reply shape of XD

    # --- events from outside ------------------------------------------------------------------

    def event_estop(self, state="on"):
        self.advance(self.now)
        self.estop = onoff(state)
        if self.estop:
            self.stop()
        return f"E-stop {'engaged' if self.estop else 'released'}"

    def event_bumper(self, n="1", state="on"):
        bit = 1 << (int(n) - 1)
        self.bumpers = (self.bumpers | bit) if onoff(state) else (self.bumpers & ~bit)
        return f"bumpers 0x{self.bumpers:02X}"

    def event_error(self, wheel="left", code="1"):
        self.errors[0 if wheel == "left" else 1] = int(code)
        return f"motor error {code} on the {wheel} wheel"


def _wrap(value, decimals):
    """Counters and odometry roll over instead of outgrowing their 10-character field (a
    reference choice: PROTOCOL.md does not say; found by fuzzing a long velocity run)."""
    r = 10 ** (9 - (decimals + 1 if decimals else 0))
    if -r < value < r:
        return value
    wrapped = ((value + r) % (2 * r)) - r
    return round(wrapped, decimals) if decimals else int(wrapped)
