"""The Combined API's errors: the device's error codes and their meanings, bytes that are no valid
message, and a device that answers ``ERRORxx`` or resets; under :class:`mocaplab.shared.errors.MocapError`."""

from __future__ import annotations

from enum import IntEnum


class Code(IntEnum):
    """The device error codes that the driver and the simulator act on, by name (the full table
    with every code's meaning is :data:`DEVICE_ERRORS`; docs/protocol.md, "Error codes")."""

    INVALID_COMMAND = 0x01
    COMMAND_TOO_LONG = 0x02
    BAD_CRC = 0x04
    BAD_PARAMETERS = 0x07
    INVALID_HANDLE = 0x08
    INVALID_PRIORITY = 0x09
    INVALID_MODE = 0x0C
    NO_TOOL = 0x0D
    HANDLE_NOT_INITIALIZED = 0x0E
    HANDLE_NOT_ENABLED = 0x0F
    SYSTEM_NOT_INITIALIZED = 0x10
    OUT_OF_RANGE = 0x23
    HANDLES_EXHAUSTED = 0x2D
    NO_SUCH_PARAMETER = 0x34
    INVALID_VALUE_TYPE = 0x35
    VALUE_OUT_OF_RANGE = 0x36
    PERMISSION_DENIED = 0x39
    TOOL_FILE_ERROR = 0x40


def error_reply(code: int) -> str:
    """The device's text reply for an error code (``ERROR0C``)."""
    return f"ERROR{int(code):02X}"


# Device error codes (ERRORxx, hex) and their meanings (docs/protocol.md, "Error codes").
DEVICE_ERRORS: dict[int, str] = {
    0x01: "invalid command",
    0x02: "command too long",
    0x03: "command too short",
    0x04: "invalid CRC calculated for command",
    0x05: "time-out on command execution",
    0x06: "unable to set up new communication parameters",
    0x07: "incorrect number of parameters",
    0x08: "invalid port handle selected",
    0x09: "invalid mode or tracking priority (must be S, D or B)",
    0x0A: "invalid LED selected",
    0x0B: "invalid LED state (must be B, F or S)",
    0x0C: "command invalid in the current mode",
    0x0D: "no tool assigned to the selected port handle",
    0x0E: "selected port handle not initialized",
    0x0F: "selected port handle not enabled",
    0x10: "system not initialized",
    0x11: "unable to stop tracking",
    0x12: "unable to start tracking",
    0x13: "unable to initialize tool-in-port, or tool or SROM fault",
    0x14: "invalid position sensor or field generator characterization parameters",
    0x15: "unable to initialize the system",
    0x16: "unable to start diagnostic mode",
    0x17: "unable to stop diagnostic mode",
    0x18: "unable to determine environmental IR or magnetic interference",
    0x19: "unable to read firmware version",
    0x1A: "internal system error",
    0x1B: "unable to initialize for environmental IR diagnostics",
    0x1C: "unable to set marker firing signature",
    0x1D: "unable to search for SROM IDs",
    0x1E: "unable to read SROM",
    0x1F: "unable to write SROM",
    0x20: "unable to select SROM",
    0x21: "unable to perform tool current test",
    0x22: "marker wavelength of an enabled tool not supported by the selected volume",
    0x23: "command parameter out of range",
    0x24: "unable to select volume",
    0x25: "unable to determine supported features list",
    0x26: "reserved",
    0x27: "reserved",
    0x28: "too many tools enabled, or tool configuration or type unsupported",
    0x29: "main processor firmware corrupt",
    0x2A: "no memory for dynamic allocation (heap full)",
    0x2B: "requested port handle not allocated",
    0x2C: "requested port handle has become unoccupied",
    0x2D: "all port handles allocated",
    0x2E: "incompatible firmware versions",
    0x2F: "invalid port description",
    0x30: "requested port already assigned a port handle",
    0x31: "reserved",
    0x32: "invalid operation for the device on this port handle",
    0x33: "feature not available",
    0x34: "user parameter does not exist",
    0x35: "invalid value type",
    0x36: "user parameter value out of range",
    0x37: "user parameter array index out of range",
    0x38: "user parameter size incorrect",
    0x39: "permission denied (read-only, or a master-only command from a monitor connection)",
    0x3A: "reserved",
    0x3B: "file not found",
    0x3C: "error writing file",
    0x3D: "error reading or removing file",
    0x3E: "reserved",
    0x3F: "reserved",
    0x40: "tool definition file error: CRC failed or invalid format",
    0x41: "tool characteristics not supported (too many markers, faces or groups)",
    0x42: "device not present",
    0xF1: "too much environmental infrared",
    0xF4: "unable to erase flash EPROM",
    0xF5: "unable to write flash EPROM",
    0xF6: "unable to read flash EPROM",
}

DEVICE_WARNINGS: dict[int, str] = {
    0x01: "possible hardware fault",
    0x02: "tool violates unique geometry constraints",
    0x03: "tool is incompatible with other loaded tools",
    0x04: "tool is incompatible with other loaded tools and violates design constraints",
    0x05: "tool specifies no marker wavelength; the default is used",
}


def error_meaning(code: int) -> str:
    return DEVICE_ERRORS.get(code, "unknown error code")


