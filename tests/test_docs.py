"""The manual is true: every relative link in README.md and docs/ points to a file (and heading) that
exists, and every `tng-studio` command they name is a real subcommand with real options."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from tng_studio.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").rglob("*.md"))]

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^\s*```")
CODE_SPAN = re.compile(r"`([^`]+)`")
OPTION = re.compile(r"(?<![\w-])(--[a-z0-9][a-z0-9-]*)")


def _prose_and_code(text: str) -> tuple[list[str], list[str]]:
    """The page's lines outside fenced code blocks, and those inside them."""
    prose: list[str] = []
    code: list[str] = []
    inside = False
    for line in text.splitlines():
        if FENCE.match(line):
            inside = not inside
        elif inside:
            code.append(line)
        else:
            prose.append(line)
    return prose, code


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = heading.strip().lower().replace("`", "")
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    prose, _ = _prose_and_code(page.read_text(encoding="utf-8"))
    seen: dict[str, int] = {}
    anchors: set[str] = set()
    for line in prose:
        m = re.match(r"^#{1,6}\s+(.*)$", line)
        if not m:
            continue
        slug = _slug(m.group(1))
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        anchors.add(slug if n == 0 else f"{slug}-{n}")
    return anchors


def _links(page: Path) -> list[str]:
    prose, _ = _prose_and_code(page.read_text(encoding="utf-8"))
    found: list[str] = []
    for line in prose:
        found.extend(LINK.findall(CODE_SPAN.sub("", line)))
    return [t for t in found if not re.match(r"^[a-z][a-z0-9+.-]*:", t)]  # http:, https:, mailto:


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_points_to_an_existing_file(page: Path) -> None:
    broken = []
    for target in _links(page):
        path_part, _, anchor = target.partition("#")
        resolved = (page.parent / path_part).resolve() if path_part else page
        if not resolved.exists():
            broken.append(f"{target}: no file {resolved.relative_to(ROOT) if resolved.is_relative_to(ROOT) else resolved}")
        elif anchor and resolved.suffix == ".md" and anchor not in _anchors(resolved):
            broken.append(f"{target}: no heading #{anchor} in {resolved.relative_to(ROOT)}")
    assert not broken, f"{page.relative_to(ROOT)} links to what does not exist: " + "; ".join(broken)


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {s for action in parser._actions for s in action.option_strings}


def _commands(page: Path) -> list[str]:
    """Every `tng-studio ...` the page names (in code blocks and code spans), and the first cells of
    README's command table, which leave out the `tng-studio` prefix."""
    prose, code = _prose_and_code(page.read_text(encoding="utf-8"))
    commands = [line[line.index("tng-studio") :].split(" #")[0] for line in code if "tng-studio " in line]
    for line in prose:
        for span in CODE_SPAN.findall(line):
            if span.startswith("tng-studio "):
                commands.append(span)
    if page.name == "README.md" and page.parent == ROOT:
        section = re.search(r"^## The command line$(.*?)^## ", page.read_text(encoding="utf-8"), re.M | re.S)
        assert section, "README.md has no '## The command line' section"
        for row in re.findall(r"^\| `([^`]+)` \|", section.group(1), re.M):
            commands.append("tng-studio " + row)
    return commands


def _check_command(command: str, root: argparse.ArgumentParser) -> list[str]:
    """What is wrong with one named command: an unknown subcommand or option."""
    tokens = command.replace("\\|", "|").split()[1:]
    if tokens and tokens[0].startswith("<"):  # a placeholder, as in `tng-studio <command> --help`
        return []
    parsers = [root]
    rest = tokens
    while rest:
        subs = _subcommands(parsers[0])
        word = rest[0]
        if not subs or word.startswith(("-", "<", "[")):
            break
        names = word.split("|")
        unknown = [n for n in names if n not in subs]
        if unknown:
            return [f"{command!r}: {' '.join(unknown)} is not a subcommand (there are: {', '.join(subs)})"]
        parsers = [subs[n] for n in names]
        rest = rest[1:]
    if parsers[0] is root:
        return [f"{command!r}: names no subcommand"]
    known = set().union(*(_options(p) for p in parsers))
    return [f"{command!r}: no option {opt}" for opt in OPTION.findall(" ".join(rest)) if opt not in known]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_named_command_is_a_real_subcommand_with_real_options(page: Path) -> None:
    root = build_parser()
    problems = [p for command in _commands(page) for p in _check_command(command, root)]
    assert not problems, f"{page.relative_to(ROOT)}: " + "; ".join(problems)


def test_the_readme_names_the_make_targets_that_exist() -> None:
    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    targets = set(re.findall(r"^([a-z][\w.-]*):", makefile, re.M))
    named = set(re.findall(r"`make ([a-z][\w-]*)`", (ROOT / "README.md").read_text(encoding="utf-8")))
    _, code = _prose_and_code((ROOT / "README.md").read_text(encoding="utf-8"))
    named |= {m for line in code for m in re.findall(r"^make ([a-z][\w-]*)", line.strip())}
    assert {"studio", "test", "check"} <= named
    assert named <= targets, f"README.md names make targets the Makefile lacks: {sorted(named - targets)}"
