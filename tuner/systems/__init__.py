"""Plant + controller families, one module each."""

from __future__ import annotations

from typing import Any

__all__ = ["gain_names"]


def gain_names(system: Any) -> tuple[str, ...]:
    """The tunable gains of a system model."""
    from tuner.systems import drive

    if system.type == "drive":
        return drive.GAINS
    raise ValueError(f"unknown system type {system.type!r}")
