"""Headless Chromium for the web view's tests and the screenshot script (Debian's chromium and
chromedriver: selenium-manager is never asked to download anything)."""

from __future__ import annotations

import shutil
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
SKIP_REASON = "no chromium/chromedriver: apt-get install chromium chromium-driver"


def have_browser() -> bool:
    return (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()) or bool(
        shutil.which("chromium") and shutil.which("chromedriver"))


def chrome(width: int = 1500, height: int = 1000):  # -> selenium.webdriver.Chrome
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    binary = CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium")
    driver = CHROMEDRIVER if Path(CHROMEDRIVER).exists() else shutil.which("chromedriver")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(binary)
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu",
              f"--window-size={width},{height}", "--force-device-scale-factor=1"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(str(driver)), options=opts)
