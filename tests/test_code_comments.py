"""Code comments and docstrings state a rule and its general reason: no dates, seeds or commit
hashes in them (measurements, with the command that printed them, live in docs/results and the
changelog)."""

from __future__ import annotations

import io
import re
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MONTHS = "January|February|March|April|May|June|July|August|September|October|November|December"
DATE = re.compile(rf"\b20\d\d-[01]\d-[0-3]\d\b|\b({MONTHS}) [0-3]?\d\b")
SEED = re.compile(r"\bseeds? \d+\b", re.IGNORECASE)
HASH = re.compile(r"\b(?=[0-9a-f]*\d)(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}\b")


def _prose(path: Path) -> list[tuple[int, str]]:
    """(line, text) of every comment and every string that stands alone as a statement (docstrings)."""
    out = []
    previous = tokenize.NEWLINE
    for tok in tokenize.generate_tokens(io.StringIO(path.read_text(encoding="utf-8")).readline):
        alone = tok.type == tokenize.STRING and previous in (tokenize.NEWLINE, tokenize.NL, tokenize.INDENT, tokenize.DEDENT)
        if tok.type == tokenize.COMMENT or alone:
            out.append((tok.start[0], tok.string))
        if tok.type not in (tokenize.COMMENT, tokenize.NL):
            previous = tok.type
    return out


def test_no_dates_seeds_or_commit_hashes_in_code_comments_or_docstrings() -> None:
    found = []
    for path in sorted([*(ROOT / "tng_studio").rglob("*.py"), *(ROOT / "sim").rglob("*.py")]):
        for line, text in _prose(path):
            for what, pattern in (("a date", DATE), ("a seed", SEED), ("a commit hash", HASH)):
                hit = pattern.search(text)
                if hit:
                    found.append(f"{path.relative_to(ROOT)}:{line}: {what} ({hit.group(0)!r})")
    assert not found, "comments and docstrings state rules, not history:\n" + "\n".join(found)
