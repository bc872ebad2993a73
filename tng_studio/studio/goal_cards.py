"""The Navigate tab's goal images: what can be clicked (:class:`GoalChoice`), an uploaded picture made
into one (:func:`read_upload`, checked against its limits before it is decoded), and the clickable
cards that show them."""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from tng_studio.errors import UsageError
from tng_studio.store import ProjectStore
from tng_studio.studio.image_header import image_header

MAX_UPLOAD_BYTES = 2_000_000
MAX_UPLOAD_SIDE = 4096  # pixels: a larger picture is refused before it is decoded
MIN_UPLOAD_SIDE = 32


@dataclass(frozen=True)
class GoalChoice:
    """An image the operator can send the robot to."""

    key: str  # "goal:<snapshot id>", "frame:<frame id>" or "upload:<n>"
    title: str  # short, for the card and the notifications
    path: str | None = None  # project-relative image path (goal snapshots, recorded frames)
    image: np.ndarray | None = field(default=None, compare=False, repr=False)  # uploads

    def load(self, store: ProjectStore) -> np.ndarray:
        if self.image is not None:
            return self.image
        assert self.path is not None
        return store.load_image(self.path)


def read_upload(name: str, content: bytes, size: tuple[int, int]) -> tuple[np.ndarray, str]:
    """An uploaded goal image as an RGB array of the camera's ``size`` (W, H), and a note of what was
    done to it. Raises UsageError naming the file, what is wrong and the limit."""
    from PIL import Image, UnidentifiedImageError

    what = f"Upload a goal image: {name}"
    limits = f"upload a PNG or JPEG camera picture of at most {MAX_UPLOAD_BYTES // 1_000_000} MB"
    if len(content) > MAX_UPLOAD_BYTES:
        raise UsageError(f"{what} is {len(content):,} bytes, over the limit of {MAX_UPLOAD_BYTES:,} bytes; {limits}")
    if not content:
        raise UsageError(f"{what} is empty; {limits}")
    _, w, h = image_header(content, what, limits)  # the size is checked before anything is decoded
    if max(w, h) > MAX_UPLOAD_SIDE or min(w, h) < MIN_UPLOAD_SIDE:
        raise UsageError(
            f"{what} is {w}×{h} pixels; upload a camera picture of at most {MAX_UPLOAD_SIDE}×{MAX_UPLOAD_SIDE} and at least "
            f"{MIN_UPLOAD_SIDE}×{MIN_UPLOAD_SIDE} pixels (the robot's camera takes {size[0]}×{size[1]})"
        )
    try:
        with Image.open(io.BytesIO(content)) as img:
            if img.format not in ("PNG", "JPEG") or img.size != (w, h):
                raise UsageError(f"{what}: its header and its image disagree (a damaged or disguised file); {limits}")
            rgb = np.asarray(img.convert("RGB"))
    except Image.DecompressionBombError as exc:
        raise UsageError(f"{what} decodes to too many pixels ({exc}); {limits}") from exc
    except UnidentifiedImageError:
        raise UsageError(f"{what} is not an image ({len(content):,} bytes that are neither PNG nor JPEG); {limits}") from None
    except (OSError, ValueError, SyntaxError) as exc:  # PIL raises SyntaxError for some broken PNG chunks
        raise UsageError(f"{what} could not be decoded ({exc}); {limits}") from exc
    note = f"{w}×{h}"
    target_aspect = size[0] / size[1]
    if abs(w / h - target_aspect) > 0.02:  # centre crop to the camera's aspect ratio
        if w / h > target_aspect:
            cw = round(h * target_aspect)
            rgb = rgb[:, (w - cw) // 2 : (w - cw) // 2 + cw]
        else:
            ch = round(w / target_aspect)
            rgb = rgb[(h - ch) // 2 : (h - ch) // 2 + ch]
        note += f", cropped to {size[0]}:{size[1]}"
    if rgb.shape[1] != size[0] or rgb.shape[0] != size[1]:
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        note += f", resized to {size[0]}×{size[1]}"
    return np.ascontiguousarray(rgb), note


def b64_file(path: Any) -> str:
    try:
        return base64.b64encode(path.read_bytes()).decode()
    except OSError:
        return ""


def b64_image(image: np.ndarray) -> str:
    ok, data = cv2.imencode(".jpg", image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 85])
    return base64.b64encode(data.tobytes()).decode() if ok else ""


def card_html(key: str, title: str, src_b64: str, button_uuid: str, classes: str = "", tip: str = "", reveal: str = "") -> str:
    """A clickable goal card: a thumbnail that presses a hidden GUI button (viser's GUI images are
    not clickable; an inline handler is, and the button fires a normal Python callback). A click
    also scrolls the element whose id is ``reveal`` into view (the trip's controls and readout,
    above the cards), unless it is in view already."""
    t = html.escape(title)
    show = f"const r = document.getElementById('{reveal}'); if (r) r.scrollIntoView({{block: 'nearest'}});" if reveal else ""
    return (
        f'<button type="button" class="tng-goal {classes}" data-goal="{html.escape(key)}" title="{html.escape(tip or title)}" '
        f"onclick=\"document.getElementById('{button_uuid}').click(); {show}\">"
        f'<img alt="goal image: {t}" src="data:image/jpeg;base64,{src_b64}"><span>{t}</span></button>'
    )


def hide_buttons_css(uuids: Sequence[str]) -> str:
    if not uuids:
        return ""
    sel = ", ".join(f"div:has(> button[id='{u}'])" for u in uuids)
    return f"<style>{sel} {{ display: none !important; }}</style>"
