"""Reference power sensor board (PROTOCOL.md §4): the state behind every §4 command.

Owns: regulators, OUT/IN ports, wheel relay, sonar loop, analog ports, battery and charging,
LEDs, the parameter table (PW/PR, persisted by PF), the cumulative current/voltage FIFOs, and the
§4.2 extension set. Handlers are named cmd_<CODE> and return either reply values (built by the
grammar) or a FLAG. Time comes in as `now`.
"""
from __future__ import annotations

import math

from .board import BoardModel, onoff

RESERVED = ord("0")  # the §4.2 answers' reserved bytes read as ASCII '0' in the vendor host

FIFO_LEN = 500


class PowerBoard(BoardModel):
    board = "power"

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.params = self.load_parameters()
        self.conveyor_params = self.load_parameters("conveyor_parameters")
        self.regulators = self.params.get(22, 255) & 0x3F  # boot state from parameter 22 (§4.1)
        self.out_bits = self.params.get(23, 0) & 0xFF
        self.in_bits = 0
        self.wheel_relay = 1
        self.sonar_on = False
        self._sonar = [0, 0, 0, 0, 0]
        self._sonar_at = None  # the loop's last reading time while it runs
        self.battery_voltage = 265  # 0.1 V
        self.current = 32           # 0.1 A
        self.charge_status = 0
        self.bumper_bits = 0
        self.leds = {"timing": [0, 5, 100, 5, 0], "toggle_mask": 0, "lights": {}}
        self.current_log: list[int] = []
        self.voltage_log: list[int] = []
        self._next_current = self.now + 1.0
        self._next_voltage = self.now + 0.5
        self.conveyor = {"run": 0, "direction": 0, "sensors": 0, "weight": 0, "ready": 0}
        self.unsaved = False

    # --- time --------------------------------------------------------------------------------

    def advance(self, now):
        super().advance(now)
        # FIFOs fill on the clock: one current sample a second, one voltage sample every 500 ms.
        self._next_current = self._fill(self.current_log, self.current, self._next_current, 1.0, now)
        self._next_voltage = self._fill(self.voltage_log, self.battery_voltage, self._next_voltage,
                                        0.5, now)
        if self.sonar_on:
            self._sonar_at = now

    @property
    def sonar(self):
        """Readings as of the last advance (computed when read: the loop runs on every tick)."""
        t = self._sonar_at
        if self.sonar_on and t is not None:
            self._sonar = [0] + [int(800 + 400 * math.sin(t * (1.3 + i * 0.7) + i)) for i in range(4)]
        return self._sonar

    @classmethod
    def _fill(cls, log, value, due, period, now):
        """The samples due by `now` (the value held all along), each at its time; -> when the
        next is due. Of a long gap only the last FIFO_LEN samples stay, so only those are
        pushed: a board made at time 0 and first asked on a host's monotonic clock (days)
        answered after a loop of one step per sample (0.3 s at 10 h up: a late first answer)."""
        if due > now:
            return due
        n = int((now - due) // period) + 1
        for _ in range(min(n, FIFO_LEN)):
            cls._push(log, value)
        if n > FIFO_LEN:
            due += (n - 1) * period   # (a short gap is stepped as before: the same float sums)
        while due <= now:
            due += period
        return due

    @staticmethod
    def _push(log, value):
        log.append(value)
        if len(log) > FIFO_LEN:
            del log[0]

    # --- §4 commands -----------------------------------------------------------------------

    def battery_level(self):
        lo, hi = self.params.get(26, 230), self.params.get(27, 285)
        return max(0, min(100, round((self.battery_voltage - lo) * 100 / max(1, hi - lo))))

    def power_status(self):
        return self.regulators | (self.wheel_relay << 6)

    def cmd_PD(self, f, now):
        words = [self.battery_voltage, self.current, 15 if self.charge_status == 3 else 0,
                 700 if self.charge_status in (2, 3, 5) else 0, self.in_bits, self.out_bits,
                 self.power_status(), self.charge_status, 251, 248]
        return self._pad(words, "PD")

    def cmd_PQ(self, f, now):
        s = self.sonar
        return self._pad([self.battery_level(), self.battery_voltage, self.current,
                          self.charge_status, self.in_bits, self.out_bits, s[1], s[2], s[3], s[0]], "PQ")

    def cmd_PA(self, f, now):
        return [512, 300, 0, 1023, 10, 20, 30, 40]

    def cmd_PE(self, f, now):
        self.regulators = f["mask"]
        return {}

    def cmd_Pe(self, f, now):
        bit = 1 << f["id"]
        self.regulators = (self.regulators | bit) if f["value"] else (self.regulators & ~bit)
        return {}

    def cmd_PM(self, f, now):
        self.wheel_relay = f["on"]
        return {}

    def cmd_PO(self, f, now):
        self.out_bits = f["mask"]
        return {}

    def cmd_Po(self, f, now):
        bit = 1 << f["id"]
        self.out_bits = (self.out_bits | bit) if f["value"] else (self.out_bits & ~bit)
        return {}

    def cmd_PI(self, f, now):
        return [self.in_bits, self.out_bits]

    def cmd_PS(self, f, now):
        self.sonar_on = bool(f["enable"])
        self.advance(now)
        return {}

    def cmd_PN(self, f, now):
        # stale (last readings) while the loop is off, zero before it ran; the 6th word the
        # vendor's reader takes (power.binary_words.PN = 6, §8) is unknown: 0
        return self._pad(list(self.sonar), "PN")

    def cmd_PW(self, f, now):
        self.params[f["id"]] = f["data"]
        self.unsaved = True
        return {}

    def cmd_PF(self, f, now):
        self.save_parameters({"parameters": self.params, "conveyor_parameters": self.conveyor_params})
        self.unsaved = False
        return {}

    def cmd_PR(self, f, now):
        n = self.grammar.word_count(self.grammar.lookup("PR", "power"))
        return [self.params.get(i, 0) & 0xFFFF for i in range(n)]

    def cmd_LD(self, f, now):
        self.leds["timing"] = list(f.values())
        return {}

    def cmd_LT(self, f, now):
        # §8: the same number is one LED id [host] or a bitmask [doc] (power.lt_meaning)
        if "led" in f:
            self.leds["toggle_led"] = f["led"]
        else:
            self.leds["toggle_mask"] = f["mask"]
        return {}

    def cmd_IC(self, f, now):
        return self._fifo(self.current_log)

    def cmd_IV(self, f, now):
        return self._fifo(self.voltage_log)

    def cmd_IR(self, f, now):
        self.current_log.clear()
        self.voltage_log.clear()
        return {}

    def _fifo(self, log):
        # 500 words always; samples not yet taken read 0 (the FIFO fills from the start).
        return list(log) + [0] * (FIFO_LEN - len(log))

    def _pad(self, words, code):
        n = self.grammar.word_count(self.grammar.lookup(code, "power"))
        return (words + [0] * n)[:n]

    # --- §4.2 extension set -------------------------------------------------------------------

    def cmd_PV(self, f, now):
        return [self.battery_level(), self.battery_voltage, self.current, self.charge_status,
                self.in_bits, self.out_bits]

    def cmd_PB(self, f, now):
        return {"reserved": RESERVED, "bumper_bits": self.bumper_bits}

    def cmd_VR(self, f, now):
        return [1, 0, 0, 0, 2026, 12, 12, 0]

    def cmd_LI(self, f, now):
        self.leds["lights"][f["id"]] = f["brightness"]
        return {}

    def cmd_PC(self, f, now):
        self.conveyor["ready"] = f["ready"]
        return {}

    def cmd_CN(self, f, now):
        self.conveyor["run"] = f["run"]
        return {}

    def cmd_CC(self, f, now):
        self.conveyor["direction"] = f["direction"]
        return {}

    def cmd_CS(self, f, now):
        state = (self.conveyor["direction"] if self.conveyor["run"] else 0) & 0x07
        return {"reserved_0": RESERVED, "reserved_1": RESERVED, "state": RESERVED | state}

    def cmd_CP(self, f, now):
        return {"reserved": RESERVED, "sensor_bits": self.conveyor["sensors"]}

    def cmd_CL(self, f, now):
        return [self.conveyor["weight"]]

    def cmd_CA(self, f, now):
        self.conveyor["weight"] = 0
        return {}

    def cmd_CW(self, f, now):
        self.conveyor_params[f["id"]] = f["data"]
        return {}

    def cmd_CF(self, f, now):
        return self.cmd_PF(f, now)

    def cmd_CR(self, f, now):
        return [self.conveyor_params.get(i, 0) for i in range(21)]

    def cmd_CD(self, f, now):
        return [self.conveyor["run"], self.conveyor["direction"]] + [0] * 12

    # --- events from outside ------------------------------------------------------------------

    def event_charging(self, status="3"):
        self.charge_status = int(status)
        return f"charge status {self.charge_status}"

    def event_in(self, bits="0"):
        self.in_bits = int(bits, 0) & 0xFF
        return f"IN bits 0x{self.in_bits:02X}"

    def event_bumper(self, n="1", state="on"):
        bit = 1 << (int(n) - 1)
        self.bumper_bits = (self.bumper_bits | bit) if onoff(state) else (self.bumper_bits & ~bit)
        return f"bumper bits 0x{self.bumper_bits:02X}"

    def event_battery(self, decivolts="265"):
        self.battery_voltage = int(decivolts)
        return f"battery {self.battery_voltage / 10:.1f} V"

