"""How the studio's browser tests, benchmark and walkthrough launch Chromium: Debian's package
(``apt-get install -y chromium``; never ``playwright install``, which downloads), headless, with
the flags that work on this machine. Each launch also gets a fresh ``--user-data-dir``."""

from __future__ import annotations

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
