"""The device's identity and user parameters: VER, APIREV, SFLIST, GET, GETINFO and SET.

:class:`Parameters` is one part of the :class:`~mocaplab.simulators.device.Device`; it owns the
device's identity and the fault asked for, and reads the mode and the replay it reports on. Besides
the tracker's own parameters it serves the simulator's ``Sim.*`` parameters: ``Sim.Trial`` (the
trial replayed, by name, or a type alone: a trial of that type), ``Sim.Hold`` (the subject holds
still), ``Sim.Pointer.Target`` (the landmark the pointer's tip rests on) and ``Sim.Fault``
(``disconnect`` or ``reboot``: the fault fires after the next tracking frame served, so a test
can make it happen at a known moment).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from mocaplab.acquisition.protocol.replies import encode_get
from mocaplab.shared.errors import Refused

from .codes import Code
from .mode import Mode
from .pointer import POINTER_TARGET
from .ports import HANDLES_OFFERED
from .replay import Replay

if TYPE_CHECKING:
    from .settings import DeviceSettings

TRIAL = "Sim.Trial"
HOLD = "Sim.Hold"
FAULT = "Sim.Fault"
FAULTS_ON_DEMAND = ("disconnect", "reboot")
SIM_PARAMETERS = (POINTER_TARGET, TRIAL, HOLD, FAULT)


class Parameters:
    """The identity and parameter commands of the device."""

    WRITABLE = {"Param.Tracking.Frame Frequency": (1.0, 1000.0),
                "Param.Tracking.Track Frequency": (0.0, 2.0),
                "Param.Tracking.Selected Volume": (1.0, 1.0),
                "Param.System Beeper": (0.0, 1.0)}

    def __init__(self, settings: DeviceSettings, mode: Mode, replay: Replay) -> None:
        self.settings = settings
        self.mode = mode
        self.replay = replay
        self.fault_request: str | None = None   # SET Sim.Fault, fired by the server

    def commands(self) -> dict[str, Callable[[str], str]]:
        return {"VER": self.ver, "APIREV": self.apirev, "SFLIST": self.sflist, "GET": self.get,
                "GETINFO": self.getinfo, "SET": self.set}

    def ver(self, params: str) -> str:
        s = self.settings
        if params == "5":
            return "013" if s.family == "aurora" else "024"
        if params not in ("0", "4"):
            raise Refused(Code.OUT_OF_RANGE)
        return (f"{s.model} Control Firmware\nNDI S/N: {s.serial_number}\n"
                f"Characterization Date: 2026-01-01\nFreeze Tag: {s.model} {s.firmware}\n"
                f"Freeze Date: 2026-01-01\n(C) mocaplab simulator")

    def apirev(self, params: str) -> str:
        return self.settings.api_revision

    def sflist(self, params: str) -> str:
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
            return f"{HANDLES_OFFERED:X}"
        if params == "03":
            return "1" + "5" + "+000000" * 10 + "1" + "0" + " "
        raise Refused(Code.OUT_OF_RANGE)

    def values(self) -> dict[str, str]:
        """Every parameter GET can read, with its value now."""
        s = self.settings
        tracking = {} if s.family == "aurora" else {    # an Aurora has no optical parameters
            "Param.Tracking.Frame Frequency": f"{self.replay.rate_hz:g}",
            "Param.Tracking.Track Frequency": "2",
            "Param.Tracking.Selected Volume": "1",
        }
        return {
            **tracking,
            "Param.System Beeper": "1",
            "Features.Firmware.Version": s.firmware,
            "Features.Hardware.Serial Number": s.serial_number,
            "Features.Hardware.Model": s.model,
            "Features.Tools.Enabled Tools": str(HANDLES_OFFERED),
            "Info.Status.System Mode": "Tracking" if self.mode.tracking else
            ("Initialized" if self.mode.initialized else "Reset"),
            POINTER_TARGET: self.replay.pointer_target or "none",
            TRIAL: self.replay.trial,
            HOLD: "0" if self.replay.held is None else "1",
            FAULT: self.fault_request or "none",
        }

    def take_fault(self) -> str | None:
        """The fault asked for with ``SET Sim.Fault``, once (the server fires it)."""
        fault, self.fault_request = self.fault_request, None
        return fault

    def _select(self, pattern: str) -> dict[str, str]:
        params = self.values()
        if pattern.endswith("*"):
            prefix = pattern[:-1]
            found = {k: v for k, v in params.items() if k.startswith(prefix)}
        else:
            found = {pattern: params[pattern]} if pattern in params else {}
        if not found:
            raise Refused(Code.NO_SUCH_PARAMETER)
        return found

    def get(self, params: str) -> str:
        return encode_get(self._select(params))

    def getinfo(self, params: str) -> str:
        lines = []
        for k, v in self._select(params).items():
            lo, hi = self.WRITABLE.get(k, ("", ""))
            kind = "Int" if k in self.WRITABLE else "String"
            access = "RW" if k in self.WRITABLE else "RO"
            lines.append(f"{k}={v};{kind};{access};{lo};{hi};;{k.rsplit('.', 1)[-1]}")
        return "\n".join(lines)

    def set(self, params: str) -> str:
        if "=" not in params:
            raise Refused(Code.BAD_PARAMETERS)
        name, value = params.split("=", 1)
        if name not in self.values():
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
            self.mode.setup_only()
            self.replay.rate_hz = v
        return "OKAY"

    def _set_sim(self, name: str, value: str) -> str:
        """The simulator's own parameters."""
        if name == POINTER_TARGET:
            # The pointer goes to a landmark and holds still there.
            self.replay.aim(None if value == "none" else value)
        elif name == TRIAL:
            # a trial of the library by name, or (a name without "/") the one to replay for a
            # trial type: what `mocaplab trial --simulator` asks, so a squat replays a squat
            trial = value if value in self.replay.library or "/" in value else \
                self.replay.of_type(value)
            if trial not in self.replay.library:
                raise Refused(Code.VALUE_OUT_OF_RANGE)
            self.replay.switch(trial)
        elif name == FAULT:
            if value != "none" and value not in FAULTS_ON_DEMAND:
                raise Refused(Code.VALUE_OUT_OF_RANGE)
            self.fault_request = None if value == "none" else value
        else:
            if value not in ("0", "1"):
                raise Refused(Code.VALUE_OUT_OF_RANGE)
            self.replay.hold(value == "1")
        return "OKAY"
