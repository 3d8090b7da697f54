"""Run by tests/test_lsl.py inside a network namespace of its own (``unshare -n``), never
outside one: LSL discovers streams by multicast and broadcast.

It brings the namespace's loopback up, serves the simulator over TCP, runs the acquisition daemon
with ``--lsl``'s frame sink and the monitor with ``--lsl``'s angle stream, resolves both streams
with pylsl, and prints one JSON object: what the bus and the monitor sent and what the LSL inlets
received, for the test to compare. Midway it drops the tracker's TCP link once.
"""

from __future__ import annotations

import fcntl
import json
import socket
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

from mocaplab.acquisition.bus.angles import decode_angles

SIOCGIFFLAGS, SIOCSIFFLAGS, IFF_UP = 0x8913, 0x8914, 0x1
BEFORE, AFTER = 200, 200          # LSL samples to read before the link drops, and after


def loopback_up() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        req = struct.pack("16sH14x", b"lo", 0)
        flags = struct.unpack("16sH", fcntl.ioctl(s, SIOCGIFFLAGS, req)[:18])[1]
        fcntl.ioctl(s, SIOCSIFFLAGS, struct.pack("16sH14x", b"lo", flags | IFF_UP))


def main() -> None:
    loopback_up()
    import numpy as np
    import pylsl
    import zmq

    from mocaplab.acquisition.bus.messages import TOPIC_ANGLES, TOPIC_FRAME
    from mocaplab.acquisition.bus.sockets import Subscriber
    from mocaplab.acquisition.services.daemon.service import Daemon, DaemonSettings
    from mocaplab.acquisition.services.lsl.outlets import AngleStream, FrameStream
    from mocaplab.acquisition.services.monitor.service import Monitor
    from mocaplab.acquisition.tracker.backend import TrackerSettings
    from mocaplab.acquisition.tracker.driver import Tracker
    from mocaplab.processing.config import default_config
    from mocaplab.simulators.device import Device, DeviceSettings
    from mocaplab.simulators.library import build_scene
    from mocaplab.simulators.server import TcpServer

    config = default_config()
    device = Device(build_scene(None, None, None, None)[0],
                    settings=DeviceSettings(preloaded=True))
    from mocaplab.simulators.faults import Faults

    # after the link drop, the device refuses connections for 0.5 s: frames are missed
    server = TcpServer(device, "127.0.0.1", 0, announce=lambda _: None,
                       faults=Faults(accept_after=0.5)).start()
    tracker = Tracker.open(server.url, TrackerSettings())
    daemon = Daemon(tracker, DaemonSettings(bus="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*",
                                            journal_dir=Path(tempfile.mkdtemp()),
                                            config=config))
    daemon.frame_sinks.append(FrameStream("mocaplab", config, tracker))
    daemon.start()
    assert daemon.wait_ready(30), "the daemon never tracked"
    monitor = Monitor(daemon.publisher.endpoint, config, publish="tcp://127.0.0.1:*",
                      context=daemon.context)
    monitor.lsl = AngleStream("mocaplab-angles", monitor.joint_names, monitor.components)
    stop = threading.Event()
    runner = threading.Thread(target=monitor.run, args=(stop,))
    runner.start()
    bus = Subscriber(daemon.publisher.endpoint, (TOPIC_FRAME,), context=daemon.context)
    angles_sub = daemon.context.socket(zmq.SUB)
    angles_sub.connect(monitor.publisher.endpoint)
    angles_sub.setsockopt(zmq.SUBSCRIBE, TOPIC_ANGLES)
    out: dict = {"bus": [], "angles": [], "lsl": [], "lsl_angles": []}
    try:
        found = {}
        for kind in ("MoCap", "Angles"):
            streams = pylsl.resolve_byprop("type", kind, timeout=30)
            assert streams, f"no {kind} stream resolved"
            found[kind] = streams[0]
        inlets = {k: pylsl.StreamInlet(v, max_buflen=60, processing_flags=0)
                  for k, v in found.items()}
        for inlet in inlets.values():
            inlet.open_stream(timeout=10)
        info = inlets["MoCap"].info(timeout=10)
        out["info"] = {"name": info.name(), "type": info.type(), "rate": info.nominal_srate(),
                       "format": info.channel_format(), "source_id": info.source_id(),
                       "count": info.channel_count(), "xml": info.as_xml()}
        ainfo = inlets["Angles"].info(timeout=10)
        out["angles_info"] = {"type": ainfo.type(), "rate": ainfo.nominal_srate(),
                              "xml": ainfo.as_xml()}
        out["device"] = {"t0": device.t0, "rate_hz": device.replay.scene.rate_hz}
        dropped = False
        deadline = time.monotonic() + 120
        while len(out["lsl"]) < BEFORE + AFTER and time.monotonic() < deadline:
            for kind, key in (("MoCap", "lsl"), ("Angles", "lsl_angles")):
                samples, stamps = inlets[kind].pull_chunk(timeout=0.05)
                out[key] += [[s, t] for s, t in zip(samples, stamps)]
            while (msg := bus.receive(timeout_s=0)) is not None:
                f = msg.frame
                out["bus"].append({
                    "frame": f.frame_number, "t_device_s": f.t_device_s,
                    "bodies": {b.name: {"visible": b.visible,
                                        "t": np.asarray(b.translation_mm).tolist(),
                                        "q": np.asarray(b.quaternion).tolist(),
                                        "m": np.asarray(b.markers_mm).tolist()}
                               for b in f.bodies}})
            while angles_sub.poll(0):
                got = decode_angles(angles_sub.recv_multipart())
                out["angles"] += [{"frame": frame, "values": values.ravel().tolist()}
                                  for frame, values in zip(got.frame.tolist(), got.values)]
            if not dropped and len(out["lsl"]) >= BEFORE:
                Tracker.one_command(server.url, "SET", "Sim.Fault=disconnect")
                dropped = True
                out["dropped_after"] = len(out["lsl"])
        out["clock"] = daemon.frame_sinks[0].outlet.clock.error() if daemon.frame_sinks else {}
    finally:
        stop.set()
        runner.join(30)
        angles_sub.close(linger=0)
        bus.close()
        monitor.close()
        daemon.stop()
        server.stop()
    json.dump(out, sys.stdout, allow_nan=True)


if __name__ == "__main__":
    main()
