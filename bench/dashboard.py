"""The dashboard's page in headless Chromium against the live chain: angles messages received and
charts redrawn per second (whether the page keeps up with the feed).

The chain is the simulator's tracker (100 Hz, over loop://), the daemon, the monitor and the
dashboard in this process; the page is the one ``mocaplab dashboard`` serves. Needs Debian's
``chromium`` and ``chromium-driver`` and ``selenium`` (the test extra).

    python bench/dashboard.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers import DashboardChain  # noqa: E402


def main() -> None:
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        chain = DashboardChain(Path(tmp))
        options = Options()
        options.binary_location = shutil.which("chromium")
        for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,1000"):
            options.add_argument(flag)
        driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
        try:
            host, port = chain.dash.address
            driver.get(f"http://{host}:{port}/")
            while not driver.execute_script("return window.mocaplab && window.mocaplab.frames > 100"):
                time.sleep(0.1)
            a = driver.execute_script("return {...window.mocaplab, t: performance.now()}")
            time.sleep(args.seconds)
            b = driver.execute_script("return {...window.mocaplab, t: performance.now()}")
        finally:
            driver.quit()
            chain.close()
    dt = (b["t"] - a["t"]) / 1000
    draws = b["draws"] - a["draws"]
    print(f"over {dt:.1f} s: {(b['frames'] - a['frames']) / dt:.1f} angles messages a second, "
          f"{draws / dt:.1f} redraws of every chart a second")


if __name__ == "__main__":
    main()
