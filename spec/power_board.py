"""Power sensor board commands: PROTOCOL.md §4 (manual 1-3) and §4.2 (vendor-host extension set).

One declaration per command, in the order of the manual. A reviewer can check each against its
row in PROTOCOL.md without running anything. Uncertain values ([?] in PROTOCOL.md) are marked
`uncertain=True`; a device profile may override them.
"""
from .command import AsciiReply, BinaryReply, FlagReply, ReadBack, command, variant
from .fields import Dec, OffsetByte, Payload, RawByte, Word

B = "power"
BIT8 = dict(lo=0, hi=255)
ADC = dict(lo=0, hi=1023)


def words(*names, **common):
    return tuple(Word(n, **common) for n in names)


def _params(n):
    return tuple(Word(f"param_{i}", note=f"parameter ID {i} (§4.1)") for i in range(n))


CHARGE_STATUS = "charge status table, PROTOCOL.md §4"
ONE_BYTE_MASK = "§8: one raw byte, value + '0' (mask 10 is ':'), as the vendor's power driver sends it"


def _mask_as_byte(field):
    """PO / PE under power.mask_encoding = "byte" (§8): the same mask, one raw byte on the wire."""
    return variant("power.mask_encoding", "byte",
                   request=(OffsetByte(field.name, lo=field.lo, hi=field.hi, note=ONE_BYTE_MASK),),
                   notes="the mask is one raw byte, value + '0'",
                   # 210 and 211 would go out as STX and ETX: no frame carries them
                   constraints=(("a mask whose byte is not STX or ETX (not 210, 211)",
                                 lambda v: v[field.name] not in (210, 211)),))


PE_MASK = Dec("mask", lo=0, hi=63, uncertain=True,
              note="bit 0 18.5 V, 1 24 V, 2 12 V, 3 10 V, 4 5 V (4 A), 5 5 V (1.5 A); bits 6-7 unused")
PO_MASK = Dec("mask", **BIT8)

COMMANDS = (
    command("PD", B, "Board status read", "§4 / manual 1-3-1", "doc",
            reply=BinaryReply(words=(
                Word("battery_voltage", unit="0.1 V", scale=0.1),
                Word("system_current", unit="0.1 A", scale=0.1),
                Word("charge_current", unit="0.1 A", scale=0.1),
                Word("charge_signal", **ADC),
                Word("in_bits", note="EX_IN7..0", **BIT8),
                Word("out_bits", **BIT8),
                Word("power_status", note="high byte error bits, low byte power bits"),
                Word("charge_status", note=CHARGE_STATUS, lo=0, hi=12),
                Word("temperature_0", unit="0.1 °C", scale=0.1),
                Word("temperature_1", unit="0.1 °C", scale=0.1),
                Word("undocumented_10", uncertain=True),
                Word("undocumented_11", uncertain=True),
            ), count=12, count_note="the manual's example and byte dump disagree [?]; "
                                    "the vendor host reads 12 words")),
    command("PQ", B, "TETRA status read", "§4 / manual 1-3-2", "doc, host",
            reply=BinaryReply(words=(
                Word("battery_level", unit="%", lo=0, hi=100),
                Word("battery_voltage", unit="0.1 V", scale=0.1),
                Word("robot_current", unit="0.1 A", scale=0.1),
                Word("charger_status", note=CHARGE_STATUS, lo=0, hi=12),
                Word("in_flags", **BIT8),
                Word("out_flags", **BIT8),
                Word("sonar_1", unit="mm"), Word("sonar_2", unit="mm"),
                Word("sonar_3", unit="mm"), Word("sonar_0", unit="mm"),
            ), count=10)),
    command("PA", B, "Analog ports read", "§4 / manual 1-3-3", "doc",
            reply=BinaryReply(words=words(*(f"adc_{i}" for i in range(8)), **ADC), count=8)),
    command("PE", B, "Regulator power on/off (bitmask)", "§4 / manual 1-3-4", "doc, ex",
            request=(PE_MASK,), read_back=ReadBack("PD", "power_status", "mask", mask=0x3F),
            variants=(_mask_as_byte(PE_MASK),)),
    command("Pe", B, "One regulator on/off", "§4 / manual 1-3-5", "doc, ex",
            request=(Dec("id", lo=0, hi=5), Dec("value", lo=0, hi=1, note="0 off, 1 on")),
            read_back=ReadBack("PD", "power_status", "value", bit="id", mask=0x3F)),
    command("PM", B, "Wheel driver board power relay on/off", "§4 / manual 1-3-6", "doc",
            request=(Dec("on", lo=0, hi=1),)),
    command("PO", B, "OUT port on/off (bitmask OUT0-OUT7)", "§4 / manual 1-3-7", "doc",
            request=(PO_MASK,), read_back=ReadBack("PI", "out_bits", "mask"),
            variants=(_mask_as_byte(PO_MASK),)),
    command("Po", B, "One OUT port on/off", "§4 / manual 1-3-8", "doc",
            request=(Dec("id", lo=0, hi=7), Dec("value", lo=0, hi=1)),
            read_back=ReadBack("PI", "out_bits", "value", bit="id")),
    command("PI", B, "IN/OUT port status read", "§4 / manual 1-3-9", "doc, ex",
            reply=BinaryReply(words=(Word("in_bits", **BIT8), Word("out_bits", **BIT8)), count=2)),
    command("PS", B, "Sonar loop enable/disable", "§4 / manual 1-3-10", "doc, ex",
            request=(Dec("enable", lo=0, hi=1),)),
    command("PN", B, "Sonar data read", "§4 / manual 1-3-11", "doc, ex",
            reply=BinaryReply(words=(
                Word("not_connected", unit="mm"),
                Word("rear_left_top", unit="mm", lo=0, hi=3000, uncertain=True),
                Word("rear_right_top", unit="mm", lo=0, hi=3000, uncertain=True),
                Word("rear_side_right_bottom", unit="mm", lo=0, hi=3000, uncertain=True),
                Word("rear_side_left_bottom", unit="mm", lo=0, hi=3000, uncertain=True),
            ), count=5, count_note="the manual's example has 5 words, the vendor's reader takes 6 "
                                   "(§8: power.binary_words.PN)")),
    command("PW", B, "Parameter write", "§4 / manual 1-3-12", "doc", persistent=True,
            request=(Dec("id", table="parameters"),
                     Dec("data", table="parameters", key="id")),
            notes="out of range -> 0x32; the vendor host sends PF right after every PW"),
    command("PF", B, "Save all parameters to flash", "§4 / manual 1-3-13", "doc", persistent=True),
    command("PR", B, "Read all parameters", "§4 / manual 1-3-14", "doc, host",
            reply=BinaryReply(words=_params(32), count=32,
                              count_note="the manual lists 27-28 words, the vendor host reads 32")),
    command("LD", B, "LED toggle timing", "§4 / manual 1-3-15", "doc, ex",
            request=(Dec("steady_brightness", lo=0, hi=100, unit="%"),
                     Dec("on_ramp", lo=0, hi=50), Dec("on_brightness", lo=0, hi=100, unit="%"),
                     Dec("off_ramp", lo=0, hi=50), Dec("off_brightness", lo=0, hi=100, unit="%"))),
    command("LT", B, "Which display LED toggles", "§4, §8 / manual 1-3-16", "doc, ex, host",
            request=(Dec("led", lo=0, hi=63, uncertain=True,
                         note="one LED id, as the vendor sends it [host]; which id is which LED "
                              "[?]"),),
            notes="same bytes as the manual's bitmask reading, another meaning (power.lt_meaning)",
            variants=(variant("power.lt_meaning", "bitmask",
                              request=(Dec("mask", lo=0, hi=63, uncertain=True,
                                           note="bit 0 left red, 1 left green, 2 left blue, 3 right "
                                                "red, 4 right green, 5 right blue [? exact bit order]"),),
                              notes="a bitmask of the six display LEDs"),)),
    command("IC", B, "Cumulative current log", "§4 / manual 1-3-17", "doc",
            reply=BinaryReply(words=(Word("current", unit="0.1 A"),), count=500,
                              count_note="500-word FIFO, one sample per second")),
    command("IV", B, "Cumulative voltage log", "§4 / manual 1-3-18", "doc, host",
            reply=BinaryReply(words=(Word("voltage", unit="0.1 V"),), count=500,
                              count_note="500-word FIFO, a sample every 500 ms")),
    command("IR", B, "Erase the cumulative buffers", "§4 / manual 1-3-19", "doc"),

    # §4.2: seen in vendor host software, not in the manual; a profile switches these on.
    command("PV", B, "Battery and IO summary", "§4.2", "host", extension=True,
            reply=BinaryReply(words=(
                Word("battery_level", unit="%", lo=0, hi=100),
                Word("battery_voltage", unit="0.1 V"), Word("current", unit="0.1 A"),
                Word("charge_status", lo=0, hi=12), Word("in_bits", **BIT8),
                Word("out_bits", **BIT8)), count=6)),
    command("PB", B, "Bumper bits", "§4.2", "host", extension=True, uncertain=True,
            reply=AsciiReply(Payload(RawByte("reserved"), RawByte("bumper_bits"))),
            notes="the host reads frame byte 3, the second payload byte"),
    command("VR", B, "Firmware version", "§4.2", "host", extension=True,
            reply=BinaryReply(words=words(*(f"version_{i}" for i in range(8))), count=8)),
    command("LI", B, "Set one light", "§4.2", "host", extension=True,
            request=(Dec("id", lo=0, hi=7, uncertain=True),
                     Dec("brightness", lo=0, hi=100, uncertain=True))),
    command("PC", B, "Charging ready", "§4.2", "host", extension=True,
            request=(Dec("ready", lo=0, hi=1),)),
    command("CN", B, "Conveyor start/stop", "§4.2", "host", extension=True,
            request=(Dec("run", lo=0, hi=1),)),
    command("CC", B, "Conveyor manual stop / CW / CCW", "§4.2", "host", extension=True,
            request=(Dec("direction", lo=0, hi=2, note="0 stop, 1 CW, 2 CCW"),)),
    command("CS", B, "Conveyor movement state", "§4.2", "host", extension=True, uncertain=True,
            reply=AsciiReply(Payload(RawByte("reserved_0"), RawByte("reserved_1"),
                                     RawByte("state", note="low 3 bits"))),
            notes="the host reads the low 3 bits of frame byte 4"),
    command("CP", B, "Conveyor sensor input", "§4.2", "host", extension=True, uncertain=True,
            reply=AsciiReply(Payload(RawByte("reserved"), Word("sensor_bits"))),
            notes="the host reads frame bytes 3-4 as a 16-bit word"),
    command("CL", B, "Load cell weight", "§4.2", "host", extension=True,
            reply=BinaryReply(words=(Word("weight", unit="0.1 kg"),), count=1)),
    command("CA", B, "Load cell calibration", "§4.2", "host", persistent=True, extension=True),
    command("CW", B, "Conveyor parameter write", "§4.2", "host", persistent=True, extension=True,
            request=(Dec("id", table="conveyor_parameters"),
                     Dec("data", table="conveyor_parameters", key="id")),
            notes="the host follows it with CF"),
    command("CF", B, "Conveyor parameter save", "§4.2", "host", persistent=True, extension=True),
    command("CR", B, "Conveyor parameters read", "§4.2", "host", extension=True,
            reply=BinaryReply(words=words(*(f"conveyor_param_{i}" for i in range(21))), count=21)),
    command("CD", B, "Conveyor data read", "§4.2", "host", extension=True,
            reply=BinaryReply(words=words(*(f"conveyor_data_{i}" for i in range(14))), count=14)),
)
