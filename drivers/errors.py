"""Errors of the bench's instruments: each names the instrument and what happened."""

from __future__ import annotations


class InstrumentError(Exception):
    """An instrument failed or refused: ``instrument`` is its name on the bench (e.g. "relay")."""

    def __init__(self, instrument: str, what: str):
        super().__init__(f"{instrument}: {what}")
        self.instrument = instrument
        self.what = what


class SetpointError(InstrumentError, ValueError):
    """A setting refused before anything was sent; the message says what is allowed."""
