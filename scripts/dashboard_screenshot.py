#!/usr/bin/env python3
"""Makes docs/dashboard.png: starts `dojo serve` (target/release/dojo) on a temporary data
directory, trains two small seeded jobs, opens the dashboard in headless Chromium with both
curves ticked and the finished job's episode playing (Watch), and saves the page.

Run from the repository root with the test venv (dojo-client, selenium, pillow):
    .venv/bin/python scripts/dashboard_screenshot.py [--out docs/dashboard.png]
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# The tests' server helper and browser setup, so the picture shows what the tests check.
sys.path.insert(0, str(REPO / "clients/python/tests"))

from PIL import Image  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402

from dojo_client import Client  # noqa: E402
from dojo_server import DojoServer  # noqa: E402
from browser import FIRST, SECOND, colour_pixels, start_browser  # noqa: E402

#: Small and seeded: two curves of about 40 episodes in well under a minute.
SAC = {"net_arch": [32, 32], "batch_size": 64, "learning_starts": 500}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs/dashboard.png")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        server = DojoServer(Path(tmp) / "data", "--max-jobs", "2").start()
        browser = None
        try:
            with Client(server.address, timeout=60) as client:
                done = client.start_job(
                    "sac", "Pendulum-v1", 6000, seed=1, hyperparams=SAC, name="sac-small",
                    labels={"team": "rl"}, eval_every_steps=2000, eval_episodes=3,
                )
                client.wait(done.job_id, timeout=600)
                live = client.start_job(
                    "sac", "Pendulum-v1", 200_000, seed=2, name="sac-long",
                    hyperparams={**SAC, "net_arch": [64, 64]}, labels={"team": "rl"},
                )
                while client.get_job(live.job_id).episodes_done < 8:
                    time.sleep(0.5)
            browser = start_browser(Path(tmp) / "chromium-profile")
            browser.set_window_size(1280, 1700)
            browser.get(f"http://{server.address}/")
            for job_id in (done.job_id, live.job_id):
                deadline = time.monotonic() + 30
                while not browser.find_elements(By.CSS_SELECTOR, f'tr[data-job="{job_id}"]'):
                    if time.monotonic() > deadline:
                        raise RuntimeError(f"{job_id} never appeared in the table")
                    time.sleep(0.2)
                browser.find_element(By.CSS_SELECTOR, f'tr[data-job="{job_id}"] .pick').click()
            deadline = time.monotonic() + 60
            while colour_pixels(browser, FIRST) < 300 or colour_pixels(browser, SECOND) < 300:
                if time.monotonic() > deadline:
                    raise RuntimeError("the curves were not drawn within a minute")
                time.sleep(0.5)
            browser.find_element(By.CSS_SELECTOR, f'tr[data-job="{done.job_id}"] .watch').click()
            canvas = browser.find_element(By.ID, "episode")
            deadline = time.monotonic() + 30
            while int(canvas.get_attribute("data-frame") or -1) < 60:
                if time.monotonic() > deadline:
                    raise RuntimeError("the episode did not play within 30 s")
                time.sleep(0.1)
            time.sleep(1.5)  # one more table refresh, so progress and curves agree
            image = Image.open(io.BytesIO(browser.get_screenshot_as_png())).convert("RGB")
            # 64 colours keep the text and curves legible at a fraction of the bytes.
            image.quantize(64).save(args.out, optimize=True)
            with Client(server.address) as client:
                client.stop_job(live.job_id)
        finally:
            if browser is not None:
                browser.quit()
            server.stop()
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
