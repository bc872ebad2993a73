"""Argument types the ``tng-studio`` subcommands share (argparse names the option in front of the
message: ``argument --passes: 0 is fewer than 1; give 1 or more``)."""

from __future__ import annotations

import argparse


def at_least_one(text: str) -> int:
    """A whole number of 1 or more (passes, trials, inputs: none of them does anything at 0)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number; give 1 or more") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is fewer than 1; give 1 or more")
    return value
