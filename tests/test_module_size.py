"""One job a module: no module of tng_studio/ or sim/ runs past MAX_LINES. A module that long is doing
several jobs; it is split by job into a package behind the same names (as store/, teach/,
learning/encoder/, learning/recogniser/ and navigation/propose/ are), so that a change to one job is
made in a file that holds only that job."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("tng_studio", "sim")
MAX_LINES = 600

# Modules that may stay longer for now, each with why. The list only shrinks: an entry whose module
# is split (or back under the limit) must go, and the test says so.
ALLOWED: set[str] = set()


def _lines(path: Path) -> int:
    return len(path.read_text(encoding="utf-8").splitlines())


def test_no_module_is_longer_than_the_limit_unless_listed_with_its_reason() -> None:
    sizes = {p.relative_to(ROOT).as_posix(): _lines(p) for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))}
    too_long = {m: n for m, n in sizes.items() if n > MAX_LINES and m not in ALLOWED}
    assert not too_long, (
        f"modules over {MAX_LINES} lines: "
        + ", ".join(f"{m} ({n})" for m, n in sorted(too_long.items()))
        + "; split each by job into a package behind the same names (or, if one must stay whole, add it to ALLOWED with why)"
    )
    stale = sorted(m for m in ALLOWED if sizes.get(m, 0) <= MAX_LINES)
    assert not stale, (
        "ALLOWED lists modules that are gone or no longer over the limit: "
        + ", ".join(f"{m} ({sizes[m]} lines)" if m in sizes else f"{m} (no such file)" for m in stale)
        + "; remove them from ALLOWED"
    )
