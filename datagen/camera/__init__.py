"""Rendering: the top-down debug view today; the synthetic front and rear cameras with issue 5."""
