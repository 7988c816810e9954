"""Imported by no stage: editing it must change no key."""

VALUE = 1
