"""Runs and measures: method registry, Mitsuba references, sweeps, results store, metrics, reports, CLI."""
