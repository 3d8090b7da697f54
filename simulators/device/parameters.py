"""The device's identity and user parameters: VER, APIREV, SFLIST, GET, GETINFO and SET.

:class:`ParameterCommands` is one part of the :class:`~mocaplab.simulators.device.Device`. Besides
the tracker's own parameters it serves the simulator's ``Sim.*`` parameters: ``Sim.Trial`` (the
trial replayed), ``Sim.Hold`` (the subject holds still), ``Sim.Pointer.Target`` (the landmark
the pointer's tip rests on) and ``Sim.Fault`` (``disconnect`` or ``reboot``: the fault fires after
the next tracking frame served, so a test can make it happen at a known moment).
"""

from __future__ import annotations

from mocaplab.acquisition.protocol.replies import encode_get

from .codes import Code, Refused
from .pointer import POINTER_TARGET
from .ports import MAX_HANDLES

TRIAL = "Sim.Trial"
HOLD = "Sim.Hold"
FAULT = "Sim.Fault"
FAULTS_ON_DEMAND = ("disconnect", "reboot")
SIM_PARAMETERS = (POINTER_TARGET, TRIAL, HOLD, FAULT)


class ParameterCommands:
    """The parameter commands of the device (a mixin: the device owns the state)."""

    WRITABLE = {"Param.Tracking.Frame Frequency": (1.0, 1000.0),
                "Param.Tracking.Track Frequency": (0.0, 2.0),
                "Param.Tracking.Selected Volume": (1.0, 1.0),
                "Param.System Beeper": (0.0, 1.0)}

    def _cmd_ver(self, params: str) -> str:
        s = self.settings
        if params == "5":
            return "013" if s.family == "aurora" else "024"
        if params not in ("0", "4"):
            raise Refused(Code.OUT_OF_RANGE)
        return (f"{s.model} Control Firmware\nNDI S/N: {s.serial_number}\n"
                f"Characterization Date: 2026-01-01\nFreeze Tag: {s.model} {s.firmware}\n"
                f"Freeze Date: 2026-01-01\n(C) mocaplab simulator")

    def _cmd_apirev(self, params: str) -> str:
        return self.settings.api_revision

    def _cmd_sflist(self, params: str) -> str:
        if self.settings.family == "aurora":      # active (wired) ports with current sensing
            table = {"00": "00000009", "01": "4", "02": "0", "04": "4",
                     "03": "1" + "9" + "+000000" * 10 + "0"}
            if params not in table:
                raise Refused(Code.OUT_OF_RANGE)
            return table[params]
        if params == "00":
            return "00000002"
        if params in ("01", "04"):
            return "0"
        if params == "02":
            return f"{MAX_HANDLES:X}"
        if params == "03":
            return "1" + "5" + "+000000" * 10 + "1" + "0" + " "
        raise Refused(Code.OUT_OF_RANGE)

    def parameters(self) -> dict[str, str]:
        s = self.settings
        tracking = {} if s.family == "aurora" else {    # an Aurora has no optical parameters
            "Param.Tracking.Frame Frequency": f"{self.rate_hz:g}",
            "Param.Tracking.Track Frequency": "2",
            "Param.Tracking.Selected Volume": "1",
        }
        return {
            **tracking,
            "Param.System Beeper": "1",
            "Features.Firmware.Version": s.firmware,
            "Features.Hardware.Serial Number": s.serial_number,
            "Features.Hardware.Model": s.model,
            "Features.Tools.Enabled Tools": str(MAX_HANDLES),
            "Info.Status.System Mode": "Tracking" if self.tracking else
            ("Initialized" if self.initialized else "Reset"),
            POINTER_TARGET: self.pointer_target or "none",
            TRIAL: self.trial,
            HOLD: "0" if self.held is None else "1",
            FAULT: self.fault_request or "none",
        }

    def take_fault(self) -> str | None:
        """The fault asked for with ``SET Sim.Fault``, once (the server fires it)."""
        fault, self.fault_request = self.fault_request, None
        return fault

    def _select(self, pattern: str) -> dict[str, str]:
        params = self.parameters()
        if pattern.endswith("*"):
            prefix = pattern[:-1]
            found = {k: v for k, v in params.items() if k.startswith(prefix)}
        else:
            found = {pattern: params[pattern]} if pattern in params else {}
        if not found:
            raise Refused(Code.NO_SUCH_PARAMETER)
        return found

    def _cmd_get(self, params: str) -> str:
        return encode_get(self._select(params))

    def _cmd_getinfo(self, params: str) -> str:
        lines = []
        for k, v in self._select(params).items():
            lo, hi = self.WRITABLE.get(k, ("", ""))
            kind = "Int" if k in self.WRITABLE else "String"
            access = "RW" if k in self.WRITABLE else "RO"
            lines.append(f"{k}={v};{kind};{access};{lo};{hi};;{k.rsplit('.', 1)[-1]}")
        return "\n".join(lines)

    def _cmd_set(self, params: str) -> str:
        if "=" not in params:
            raise Refused(Code.BAD_PARAMETERS)
        name, value = params.split("=", 1)
        if name not in self.parameters():
            raise Refused(Code.NO_SUCH_PARAMETER)
        if name in SIM_PARAMETERS:
            return self._set_sim(name, value)
        if name not in self.WRITABLE:
            raise Refused(Code.PERMISSION_DENIED)
        try:
            v = float(value)
        except ValueError:
            raise Refused(Code.INVALID_VALUE_TYPE) from None
        lo, hi = self.WRITABLE[name]
        if not lo <= v <= hi:
            raise Refused(Code.VALUE_OUT_OF_RANGE)
        if name == "Param.Tracking.Frame Frequency":
            self._setup_only()
            self.rate_hz = v
        return "OKAY"

    def _set_sim(self, name: str, value: str) -> str:
        """The simulator's own parameters."""
        if name == POINTER_TARGET:
            # The pointer goes to a landmark and holds still there.
            if value != "none" and value not in self.scene.landmarks:
                raise Refused(Code.VALUE_OUT_OF_RANGE)
            self.pointer_target = None if value == "none" else value
        elif name == TRIAL:
            if value not in self.library:
                raise Refused(Code.VALUE_OUT_OF_RANGE)
            self.switch(value)
        elif name == FAULT:
            if value != "none" and value not in FAULTS_ON_DEMAND:
                raise Refused(Code.VALUE_OUT_OF_RANGE)
            self.fault_request = None if value == "none" else value
        else:
            if value not in ("0", "1"):
                raise Refused(Code.VALUE_OUT_OF_RANGE)
            self.hold(value == "1")
        return "OKAY"
