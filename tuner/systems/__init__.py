"""Plant + controller families, one module each."""

from __future__ import annotations

from typing import Any

__all__ = ["gain_names"]


def gain_names(system: Any) -> tuple[str, ...]:
    """The tunable gains of a system model."""
    from tuner.systems import drive, unstable

    if system.type == "drive":
        return drive.GAINS
    if system.type == "unstable_object":
        return unstable.GAINS_THREE_LOOP if system.loops == 3 else unstable.GAINS_TWO_LOOP
    if system.type == "digital_tracking":
        return ("K", "c1", "c2") if system.feedforward == "optimised" else ("K",)
    raise ValueError(f"unknown system type {system.type!r}")
