"""Command-line options shared by several commands (typer only: no numerics here)."""

from __future__ import annotations

import typer

SAMPLER_OPTIONS = {
    "chains": ("--chains", "NUTS chains (default 4)."),
    "warmup": ("--warmup", "Warmup iterations per chain (1000)."),
    "draws": ("--draws", "Draws per chain (1000)."),
    "seed": ("--seed", "Random seed (0): same seed, same draws."),
}
"""The sampler options of ``calibrate``, declared once (``batch`` passes them on)."""


def sampler_option(name: str, note: str = ""):
    """The typer option ``name`` of :data:`SAMPLER_OPTIONS` (default: the config's value)."""
    flag, text = SAMPLER_OPTIONS[name]
    return typer.Option(None, flag, help=text + note)
