"""Reference TCP/IP module (PROTOCOL.md §6): the robot behind port 5100, sans-I/O.

Owns: pose and odometry that move while navigating or jogging, battery and charging, E-stop and
bumper, GPIO, maps and locations stored under the state directory, navigation goals whose
running status walks through the GoalStatus numbers at the set maximum speed, docking, JOG, MM.
`handle(message, now)` takes one request (as cut at its ',XX') and returns the answer bytes, or
None where the command answers nothing. It never sleeps and reads no clock.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from tetra_conformance.spec.tcp_module import NAK, NAME_RE, TcpGrammar, tcp_grammar

PENDING, ACTIVE, PREEMPTED, SUCCEEDED, ABORTED = 0, 1, 2, 3, 4


class NameError_(ValueError):
    pass


def _len_made_right(message: bytes) -> bytes:
    """The `lenient-len` fault: the vendor's server never reads LEN, so any LEN passes."""
    parts = message.split(b",")
    if len(parts) >= 4 and parts[0].strip() == b"DS":
        parts[1] = str(len(parts) - 3).encode()
    return b",".join(parts)


class TcpRobot:
    def __init__(self, revision="manual", state_dir=None, faults=(), now=0.0, max_name_len=64):
        self.grammar: TcpGrammar = tcp_grammar(revision)
        self.faults = frozenset(faults)
        self.state_dir = Path(state_dir) if state_dir else None
        self.max_name_len = max_name_len
        self.now = now
        self.x = self.y = self.yaw = 0.0
        self.linear = self.angular = 0.0
        self.max_speed = 0.5
        self.battery = 100
        self.charging = 2       # as in the manual's STATUS example (§6)
        self.emg = 0
        self.bumper = 0
        self.running = PENDING
        self.gpio_in = [0] * 8
        self.gpio_out = [0] * 8
        self.goal = None        # (x, y, yaw)
        self.move_left = None   # metres left of an MM move
        self.mode = "idle"      # idle | mapping | navigating
        self.map = None
        self._mem_maps: set = set()
        self._mem_locations: dict = {}
        self.answered = 0
        self.rejections: list[str] = []

    # --- time ------------------------------------------------------------------------------------

    def advance(self, now):
        dt = now - self.now
        if dt <= 0:
            return
        self.now = now
        if self.emg:
            self.linear = self.angular = 0.0
            return
        if self.goal is not None:
            gx, gy, gyaw = self.goal
            dist = math.hypot(gx - self.x, gy - self.y)
            step = self.max_speed * dt
            self.linear = self.max_speed
            if step >= dist:
                self.x, self.y, self.yaw = gx, gy, gyaw
                self.goal, self.linear, self.running = None, 0.0, SUCCEEDED
                if self.charging in (0, 1):
                    self.charging = 1
            else:
                self.yaw = math.atan2(gy - self.y, gx - self.x)
                self.x += step * math.cos(self.yaw)
                self.y += step * math.sin(self.yaw)
                self.running = ACTIVE
            return
        if self.linear or self.angular:
            step = self.linear * dt
            if self.move_left is not None:
                if abs(step) >= self.move_left:
                    step = math.copysign(self.move_left, step)
                    self.move_left = None
                    self.linear = 0.0
                else:
                    self.move_left -= abs(step)
            self.x += step * math.cos(self.yaw)
            self.y += step * math.sin(self.yaw)
            self.yaw += self.angular * dt

    # --- requests ----------------------------------------------------------------------------------

    def handle(self, message: bytes, now: float) -> bytes | None:
        self.advance(now)
        if "lenient-len" in self.faults:
            message = _len_made_right(message)
        d = self.grammar.decode(message)
        if d.kind == "invalid":
            return None if "no-nak" in self.faults else NAK
        if "unknown-silent" in self.faults and d.kind == "request" and d.command \
                and d.command not in self.grammar.commands:
            return None
        if d.kind != "request" or d.errors:
            self.rejections.append(f"{message[:80]!r}: {'; '.join(d.errors) or 'not a request'}")
            return None if "no-nak" in self.faults else NAK
        cmd = self.grammar.lookup(d.command)
        try:
            data = getattr(self, "cmd_" + d.command)(d.fields, list(d.values))
        except NameError_ as exc:
            self.rejections.append(str(exc))
            return NAK
        if cmd.answers == "none":
            return None
        self.answered += 1
        if "drop-answer" in self.faults and self.answered % 3 == 0:
            return None
        params = list(d.values)
        if "odom-variants-swapped" in self.faults and d.command == "ODOM":
            params = [3 - d.values[0]]
        out = self.grammar.encode_response(d.command, data or (), params)
        if "len-off-by-one" in self.faults and self.grammar.decode(out).kind == "response":
            parts = out.split(b",")
            parts[1] = str(int(parts[1]) + 1).encode()
            out = b",".join(parts)
        return out

    # --- storage: names become file names, so only plain names pass --------------------------------

    def _name(self, name: str) -> str:
        if not NAME_RE.match(name) or len(name) > self.max_name_len or name in (".", ".."):
            raise NameError_(f"{name!r} is not a plain name (letters, digits, _ and -, at most "
                             f"{self.max_name_len} characters); nothing was written")
        return name

    def _dir(self, kind):
        d = self.state_dir / kind
        d.mkdir(parents=True, exist_ok=True)
        return d

    def maps(self):
        if self.state_dir:
            return sorted(p.stem for p in self._dir("maps").glob("*.map"))
        return sorted(self._mem_maps)

    def locations(self) -> dict:
        if self.state_dir:
            out = {}
            for p in sorted(self._dir("locations").glob("*.json")):
                try:
                    out[p.stem] = json.loads(p.read_text())
                except ValueError:
                    continue
            return out
        return dict(self._mem_locations)

    def _save(self, kind, name, content):
        name = self._name(name)
        if self.state_dir:
            path = self._dir(kind) / (name + (".map" if kind == "maps" else ".json"))
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(content))
            tmp.replace(path)
        elif kind == "maps":
            self._mem_maps.add(name)
        else:
            self._mem_locations[name] = content

    def _delete(self, kind, name):
        name = self._name(name)
        if self.state_dir:
            path = self._dir(kind) / (name + (".map" if kind == "maps" else ".json"))
            if path.exists():
                path.unlink()
        else:
            (self._mem_maps.discard(name) if kind == "maps" else self._mem_locations.pop(name, None))

    # --- §6 commands ---------------------------------------------------------------------------------

    def quat(self):
        return (0.0, 0.0, math.sin(self.yaw / 2), math.cos(self.yaw / 2))

    def pose6(self):
        return (self.x, self.y) + self.quat()

    def status5(self):
        return (self.battery, self.emg, self.bumper, self.charging, self.running)

    def cmd_ODOM(self, f, v):
        if (f["what"] == 2) != ("odom-variants-swapped" in self.faults):
            return (self.linear, self.angular)
        return (self.x, self.y, 0.0) + self.quat()

    def cmd_AMCL(self, f, v):
        return self.pose6()

    def cmd_STATUS(self, f, v):
        return self.status5()

    def cmd_MAPLIST(self, f, v):
        return tuple(self.maps())

    def cmd_LOCLIST(self, f, v):
        return tuple(self.locations())

    def cmd_DATA(self, f, v):
        return self.pose6() + self.status5()

    def cmd_GPIO(self, f, v):
        return tuple(self.gpio_in) + tuple(self.gpio_out)

    def cmd_DOC(self, f, v):
        mode = f["mode"]
        self.goal = (0.0, 0.0, 0.0)
        self.running = ACTIVE
        self.charging = 3 if mode == 1 else 11

    def cmd_SLAM(self, f, v):
        self.mode = "mapping"

    def cmd_MSV(self, f, v):
        self._save("maps", f["map"], {"origin": [self.x, self.y]})

    def cmd_KILL(self, f, v):
        self.mode = "idle"
        self.goal = None

    def cmd_NAV(self, f, v):
        self._name(f["map"])
        self.mode, self.map = "navigating", f["map"]

    def cmd_GO2(self, f, v):
        qz, qw = f["quat_z"], f["quat_w"]
        self._goto(f["pos_x"], f["pos_y"], 2 * math.atan2(qz, qw))

    def _goto(self, x, y, yaw):
        self.goal = (x, y, yaw)
        self.move_left = None
        self.running = ACTIVE
        self.charging = 1

    def cmd_GO1(self, f, v):
        loc = self.locations().get(self._name(f["location"]))
        if loc is None:
            raise NameError_(f"no location called {f['location']!r}")
        self._goto(loc["x"], loc["y"], loc["yaw"])
        return (loc["x"], loc["y"], 0.0, 0.0, math.sin(loc["yaw"] / 2), math.cos(loc["yaw"] / 2))

    def cmd_GOCXL(self, f, v):
        if self.goal is not None:
            self.goal = None
            self.linear = 0.0
            self.running = PREEMPTED

    def cmd_LSV(self, f, v):
        self._save("locations", f["location"], {"x": self.x, "y": self.y, "yaw": self.yaw})
        return (f["location"],)

    def cmd_SPEED(self, f, v):
        self.max_speed = f["max_speed"]
        return (self.max_speed,)

    def cmd_OUT(self, f, v):
        self.gpio_out = [int(x) for x in v]

    def cmd_SOUT(self, f, v):
        self.gpio_out[f["output"]] = f["value"]

    def cmd_LDL(self, f, v):
        self._delete("locations", f["location"])
        return (f["location"],)

    def cmd_MDL(self, f, v):
        self._delete("maps", f["map"])
        return (f["map"],)

    def cmd_JOG(self, f, v):
        self.goal, self.move_left = None, None
        self.linear, self.angular = f["linear"], f["angular"]

    def cmd_MM(self, f, v):
        self.goal = None
        self.linear = math.copysign(f["speed"], f["distance"])
        self.angular = 0.0
        self.move_left = abs(f["distance"])

    # --- events from outside ---------------------------------------------------------------------

    def event(self, name, *args):
        if name == "estop":
            self.emg = int(args[0] in ("on", "1")) if args else 1
            return f"E-stop {'engaged' if self.emg else 'released'}"
        if name == "bumper":
            self.bumper = int(args[0]) if args else 1
            return f"bumper {self.bumper}"
        if name == "charging":
            self.charging = int(args[0]) if args else 3
            return f"charging {self.charging}"
        if name == "battery":
            self.battery = int(args[0])
            return f"battery {self.battery} %"
        if name == "in":
            self.gpio_in[int(args[0])] = int(args[1])
            return f"in{args[0]} = {args[1]}"
        raise ValueError(f"unknown event {name!r}; known: estop, bumper, charging, battery, in")
