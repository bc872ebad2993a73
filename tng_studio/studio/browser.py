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


class PageControls:
    """The studio's controls on one Playwright page, found as a person finds them: by their
    labels. Shared by the browser tests (``tests/studio_page.py``) and the walkthrough."""

    page: object  # a playwright Page (the package is a test and docs dependency only)

    def button(self, name: str):  # type: ignore[no-untyped-def]
        return self.page.get_by_role("button", name=name, exact=True)  # type: ignore[attr-defined]

    def click(self, name: str) -> None:
        self.button(name).click()

    def fill(self, label: str, text: str) -> None:
        """Type into the text field after ``label`` and leave it: viser sends a field's value on change."""
        field = self.page.locator(f"xpath=//*[normalize-space(text())='{label}']/following::input[1]")  # type: ignore[attr-defined]
        field.fill(text)
        field.press("Tab")

    def choose(self, label: str, option: str) -> None:
        self.page.get_by_role("combobox", name=label, exact=True).click()  # type: ignore[attr-defined]
        self.page.get_by_role("option", name=option, exact=True).click()  # type: ignore[attr-defined]
