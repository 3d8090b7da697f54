"""A public Combined API client we did not write (ndicapi's ndicapy) drives the simulator as it
drives a Vega, and reads the replayed trial's poses.

The simulator runs as its own process (``mocaplab simulate``), as a tracker would: ndicapy's C
calls block without releasing the GIL, so a server thread in the test process would starve.
"""

import ndicapy
import numpy as np
import pytest

from mocaplab.chain import Child
from mocaplab.simulators.library import build_scene

pytestmark = pytest.mark.processes


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    scene, _ = build_scene(None, None, None, None)   # the same built-in trial the process serves
    folder = tmp_path_factory.mktemp("roms")
    sim = Child("simulate", ["simulate", "--listen", "127.0.0.1:0", "--tools-out", str(folder)],
                folder / "logs")
    try:
        url = sim.wait_announcement("ready", 60)["tracker"]     # written after the tool files
        host, port = url.removeprefix("tcp://").rsplit(":", 1)
        roms = [str(folder / f"{name}.rom") for name in scene.names]
        yield (host, int(port)), scene, roms
    finally:
        assert sim.stop(10) == 0


def test_ndicapy_tracks_the_replayed_trial(served):
    (host, port), scene, roms = served
    dev = ndicapy.ndiOpenNetwork(host, port)
    assert dev is not None
    try:
        assert ndicapy.ndiCommand(dev, "INIT:") == "OKAY"
        assert ndicapy.ndiCommand(dev, "APIREV:").startswith("G.003")
        handles = []
        for rom in roms:
            reply = ndicapy.ndiCommand(dev, "PHRQ:*********1****")
            handle = int(reply, 16)
            ndicapy.ndiPVWRFromFile(dev, handle, rom)
            assert ndicapy.ndiGetError(dev) == 0, ndicapy.ndiErrorString(ndicapy.ndiGetError(dev))
            handles.append(handle)
        for h in handles:
            assert ndicapy.ndiCommand(dev, f"PINIT:{h:02X}") == "OKAY"
            assert ndicapy.ndiCommand(dev, f"PENA:{h:02X}D") == "OKAY"
        assert ndicapy.ndiCommand(dev, "TSTART:") == "OKAY"
        checked = 0
        for _ in range(5):
            try:
                ndicapy.ndiCommand(dev, "BX:0801")
            except UnicodeDecodeError:
                pass  # ndicapy 3.7.6 hands binary replies back as str (protocol doc section 10)
            for i, h in enumerate(handles):
                port_char = bytes([h])            # ndicapy takes the handle as one raw byte
                frame = ndicapy.ndiGetBXFrame(dev, port_char)
                k = frame % scene.n_frames
                xf = ndicapy.ndiGetBXTransform(dev, port_char)
                if not scene.visible(k, i):
                    assert xf == "MISSING"
                    continue
                q, t = np.array(xf[:4]), np.array(xf[4:7])
                np.testing.assert_allclose(q, scene.quaternion[k, i], atol=1e-5)
                np.testing.assert_allclose(t, scene.translation_mm[k, i], atol=1e-3)
                checked += 1
        assert checked >= 5 * len(handles) // 2
        assert ndicapy.ndiCommand(dev, "TSTOP:") == "OKAY"
    finally:
        ndicapy.ndiCloseNetwork(dev)
