"""docs/figures/webview.png: the web view mid-flight of ``gcs start --sim --mission
missions/arrow.yaml`` (a script, not a test: ``.venv/bin/python -m tests.web.screenshot``)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from tests.support.net import free_tcp_port
from tests.web.browser import chrome
from tests.web.test_web_browser import Proc, positions, wait_for

ROOT = Path(__file__).resolve().parents[2]


def main(out: str = str(ROOT / "docs" / "figures" / "webview.png"), after_s: float = 22.0
         ) -> int:
    http, bus = free_tcp_port(), free_tcp_port()
    proc = Proc(["start", "--sim", "--mission", str(ROOT / "missions" / "arrow.yaml"), "-q",
                 "--web", f"127.0.0.1:{http}", "--listen", f"tcp/127.0.0.1:{bus}"])
    d = chrome(1600, 1000)
    try:
        url = proc.wait_line("web view: ", 60).split("web view: ", 1)[1].strip()
        d.get(url)
        wait_for(lambda: len(positions(d)) == 7, 60, "seven vehicles")
        wait_for(lambda: d.execute_script(
            "return document.getElementById('phase').dataset.phase") == "goals", 90, "goals")
        time.sleep(after_s)  # mid-flight: past the sphere, paths drawn
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        d.save_screenshot(out)
        print(out)
    finally:
        d.quit()
        proc.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:2]))
