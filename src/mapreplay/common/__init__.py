"""Helpers every layer may use: atomic files and their modes, thread limits."""
