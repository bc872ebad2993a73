"""The studio's look from ``web_assets/``: theme, titlebar logo, CSS and help text, applied through
viser's public API (``configure_theme``, a ``data:`` URL image, ``gui.add_html``/``add_markdown``)."""

from __future__ import annotations

import base64
from functools import cache
from pathlib import Path
from typing import Literal

import viser
from viser.theme import TitlebarConfig, TitlebarImage

WEB_ASSETS = Path(__file__).resolve().parents[2] / "web_assets"
BRAND = (31, 122, 90)  # the studio's green
CONTROL_WIDTH: Literal["small", "medium", "large"] = "large"
# What the floating controls cover of the 3D view's right side (pixels): viser draws the "large"
# control width 24 em wide at 16 px an em, 1 em from the page's edge.
CONTROLS_PX = 24 * 16 + 16


@cache
def read(name: str) -> str:
    """A file of ``web_assets/`` as text."""
    path = WEB_ASSETS / name
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise FileNotFoundError(f"{path}: studio asset missing ({exc.strerror}); reinstall TNG Studio from its source tree") from exc


def css() -> str:
    return f"<style>{read('studio.css')}</style>"


def help_markdown() -> str:
    return read("help.md")


def apply_theme(server: viser.ViserServer) -> None:
    logo = "data:image/svg+xml;base64," + base64.b64encode(read("logo.svg").encode()).decode()
    server.gui.configure_theme(
        titlebar_content=TitlebarConfig(
            buttons=None, image=TitlebarImage(image_url_light=logo, image_url_dark=None, image_alt="TNG Studio", href=None)
        ),
        control_width=CONTROL_WIDTH,
        show_share_button=False,  # the share button opens a tunnel to an outside server
        brand_color=BRAND,
    )
