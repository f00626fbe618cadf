"""Turning recordings into the schema-1 layout: synchronise, check, interpolate, write."""
