"""What a simulated device is: its identity (model, serial number, API revision, firmware), its
family (Polaris or Aurora), how it replays and what it holds at power-up."""

from __future__ import annotations

from dataclasses import dataclass, field

from mocaplab.processing.config import Pointer


@dataclass
class DeviceSettings:
    api_revision: str = "G.003.004"
    serial_number: str = "P9-SIM01"
    model: str = "Polaris Vega"
    firmware: str = "009.000.003"  # not a freeze tag that makes public clients poll TX
    speed: float = 1.0
    loop: bool = True
    bit_order: str = "first"
    preloaded: bool = False   # every body's tool already in a port at power-up (wired tools)
    pointer: Pointer = field(default_factory=Pointer)   # the lab file's [pointer]: name, tip
    family: str = "polaris"   # "aurora": wired sensors, no user parameters (:mod:`..aurora`)


def aurora_settings(**kw) -> DeviceSettings:
    """An Aurora's identity (docs/aurora.md): its freeze tag, API revision and serial number."""
    kw.setdefault("firmware", "Rev 015")
    return DeviceSettings(api_revision="D.001.007", serial_number="SCU-SIM1", model="AURORA",
                          family="aurora", **kw)
