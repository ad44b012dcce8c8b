"""Headless Chromium for the dashboard tests and scripts/dashboard_screenshot.py: Debian's
chromium and chromium-driver, driven by Selenium, and pixel counts of the curve canvas."""

from __future__ import annotations

import io
from pathlib import Path

from PIL import Image
from selenium import webdriver
from selenium.webdriver.chrome.options import Options
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.remote.webdriver import WebDriver

from helpers import hex_rgb

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
#: The machine's network is closed: without these Chromium stalls on refused connections
#: (updates, sync, QUIC probes), and its sandbox needs privileges a container lacks.
CHROMIUM_FLAGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=1280,1600",
]
#: The page's first two curve colours (dashboard.js COLORS), in tick order.
FIRST, SECOND = "#1f77b4", "#d62728"


def have_browser() -> bool:
    """Whether Chromium and its driver are installed."""
    return CHROMIUM.is_file() and CHROMEDRIVER.is_file()


def start_browser(profile: Path) -> WebDriver:
    """Headless Chromium with a fresh profile, driven through Debian's chromedriver (given
    explicitly, so Selenium Manager never looks for one on the network)."""
    options = Options()
    options.binary_location = str(CHROMIUM)
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={profile}")
    driver = webdriver.Chrome(service=Service(executable_path=str(CHROMEDRIVER)), options=options)
    driver.set_page_load_timeout(30)
    return driver


def colour_pixels(
    driver: WebDriver, colour: str, tolerance: int = 40, canvas: str = "curves"
) -> int:
    """How many pixels of a canvas (the curves by default) are within `tolerance` of `colour`
    (per channel)."""
    png = driver.find_element(By.ID, canvas).screenshot_as_png
    image = Image.open(io.BytesIO(png)).convert("RGB")
    r0, g0, b0 = hex_rgb(colour)
    data = image.tobytes()
    return sum(
        1
        for i in range(0, len(data), 3)
        if abs(data[i] - r0) <= tolerance
        and abs(data[i + 1] - g0) <= tolerance
        and abs(data[i + 2] - b0) <= tolerance
    )
