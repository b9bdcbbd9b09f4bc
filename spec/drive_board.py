"""Drive board commands: PROTOCOL.md §5 (manual 1-4) plus BV (§2.4, vendor host and real firmware)
and PE (§8, vendor host).

Speed limits follow drive parameter 8 (maximum speed, 1500 mm/s by default); the parameter
table itself is not grammar but profile data (it was lost in the OCR, §5).

Where PROTOCOL.md §8 finds the sources disagree, the declaration is the default's reading and
each other reading is a `variant` named by its setting (spec/settings.py).
"""
import dataclasses

from .command import AsciiReply, BVReply, FlagReply, ReadBack, command, variant
from .fields import Dec, Digit, Nibble, Padded2, Payload, RawByte, SignMag16, SignMag32, Text10, Word

B = "drive"
SPEED = dict(lo=-1500, hi=1500, unit="mm/s", note="limited by drive parameter 8")
I32 = dict(lo=-2147483647, hi=2147483647)




def _ac1(theta):
    return AsciiReply(Payload(Text10("x", unit="mm", decimals=1), Text10("y", unit="mm", decimals=1),
                              theta))


def _heading(unit, hi):
    return Word("heading", unit=unit, lo=0, hi=hi, note="§8: 0.1° on a real board [field]")


def _with_heading(field):
    """BV's reply with another heading field (the E-stop form, a separate setting, is kept)."""
    return lambda reply: dataclasses.replace(
        reply, fields=tuple(field if f.name == "heading" else f for f in reply.fields))


COMMANDS = (
    command("AA", B, "Drive status read", "§5 / manual 1-4-2", "doc, ex",
            reply=AsciiReply(Payload(
                RawByte("left_status", uncertain=True,
                        note="bits: error present, motor power, in position, run, servo on [? order]"),
                RawByte("left_error", note="motor error code (table 4-4, lost in the OCR)"),
                RawByte("right_status", uncertain=True),
                RawByte("right_error"),
                Nibble("bumpers_8_5", lo=0, hi=15),
                Nibble("bumpers_4_1", lo=0, hi=15),
                Nibble("estop", lo=0, hi=1, note="bit 0 E-stop"),
                Nibble("direction", lo=0, hi=3, uncertain=True,
                       note="00 rotate left or stop, 01 forward, 10 reverse, 11 rotate right"),
            ))),
    command("AC0", B, "Encoder positions read", "§5 / manual 1-4-3", "doc",
            reply=AsciiReply(Payload(Text10("left", unit="counts"), Text10("right", unit="counts")))),
    command("AC1", B, "Coordinates read", "§5, §8 / manual 1-4-4", "doc, ex, host",
            reply=_ac1(Text10("theta", unit="0.1 deg", decimals=1)),
            notes="at power on X = 0, Y = 0, theta = 900.0 (0.1°, §8)",
            variants=(variant("drive.ac1_theta", "tenths-integer",
                              reply=_ac1(Text10("theta", unit="0.1 deg")),
                              notes="theta a whole number of 0.1° (900)"),
                      variant("drive.ac1_theta", "degrees",
                              reply=_ac1(Text10("theta", unit="deg", decimals=1)),
                              notes="theta in degrees (90.0)"))),
    command("CX", B, "Set coordinates", "§5 / manual 1-4-5", "doc",
            request=(Dec("x", unit="0.1 mm", **I32), Dec("y", unit="0.1 mm", **I32),
                     Dec("theta", unit="0.1 deg", lo=-3600, hi=3600, uncertain=True)),
            notes="only with servo off, else 0x32", requires=("servo_off",)),
    command("BD", B, "Position move", "§5 / manual 1-4-6", "doc, ex", motion=True,
            request=(Digit("type", lo=0, hi=2, note="0 straight, 2 rotate, 1 [?]"),
                     Digit("pass", lo=0, hi=1, uncertain=True),
                     Dec("data", lo=-1000000, hi=1000000, uncertain=True,
                         unit="0.1 mm or 0.01 deg")),
            notes="BD0010000 = 1 m forward, BD209000 = turn 90 deg",
            requires=("position_mode", "servo_on")),
    command("BE", B, "Velocity in speed mode", "§5 / manual 1-4-7", "doc, ex", motion=True,
            request=(Dec("left", **SPEED), Dec("right", **SPEED)),
            notes="stops both motors when no command arrives within parameter 30 (2000 ms)",
            requires=("velocity_mode", "servo_on")),
    command("BH", B, "Velocity in position mode", "§5 / manual 1-4-8", "doc, ex", motion=True,
            request=(Dec("left", **SPEED), Dec("right", **SPEED)),
            requires=("position_mode", "servo_on")),
    command("BV", B, "Set wheel speeds and read back state", "§2.4", "host, field",
            motion=True, binary_request=True,
            request=(SignMag16("left", **SPEED), SignMag16("right", **SPEED)),
            reply=BVReply(fields=(
                SignMag32("x", unit="mm", **I32), SignMag32("y", unit="mm", **I32),
                _heading("0.1 deg", 3599), RawByte("bumper"), RawByte("emg"))),
            notes="heading 900 at power on; under E-stop the reply is only 02 32 03 31",
            requires=("velocity_mode", "servo_on"),
            variants=(variant("drive.bv_heading", "0.01deg", reply=_with_heading(_heading("0.01 deg", 35999)),
                              notes="heading in 0.01° (9000 at power on)"),
                      variant("drive.bv_estop_reply", "full",
                              reply=lambda r: dataclasses.replace(r, estop="full"),
                              notes="under E-stop the 16-byte frame with FLAG 0x32"))),
    command("PE", B, "Charging relay on/off, on the drive port", "§8", "host",
            request=(Dec("mask", lo=0, hi=255, uncertain=True,
                         note="decimal ASCII: PE255 charging relay on, PE127 off [host]; the "
                              "other values' meaning [?]"),),
            enabled_by=("drive.pe_command", "answered"),
            notes="the vendor's drive driver sends it; not in the manual (drive.pe_command)"),
    command("CG", B, "Clear motor errors", "§5 / manual 1-4-9", "doc, ex"),
    command("DB", B, "Servo on/off", "§5 / manual 1-4-10", "doc, ex",
            request=(Digit("left", lo=0, hi=1), Digit("right", lo=0, hi=1))),
    command("CZ", B, "Control mode", "§5 / manual 1-4-11", "doc, ex",
            request=(Digit("left_mode", lo=0, hi=1), Digit("right_mode", lo=0, hi=1)),
            # Only CZ11 and CZ00 are documented; the reference refuses mixed modes (0x32).
            constraints=(("both wheels in the same mode (CZ11 or CZ00)",
                          lambda v: v["left_mode"] == v["right_mode"]),),
            notes="CZ11 velocity mode, CZ00 position mode"),
    command("XL", B, "Read one drive parameter", "§5 / manual 1-4-12", "doc, host",
            request=(Dec("id", table="parameters"),),
            reply=AsciiReply(Payload(Dec("value")))),
    command("XB", B, "Write one drive parameter", "§5 / manual 1-4-13", "doc, host", persistent=True,
            request=(Padded2("id", table="parameters"),
                     Dec("value", table="parameters", key="id")),
            read_back=ReadBack("XL", "value", "value", key="id"),
            notes="XB05438: ID 5, value 438"),
    command("XD", B, "Save parameters to flash", "§5 / manual 1-4-14", "doc, host", persistent=True,
            reply=FlagReply(ok=0x34), notes="0x34 on success [host]; refused while servo is on",
            requires=("servo_off",)),
)
