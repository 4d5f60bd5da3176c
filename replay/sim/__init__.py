"""Synthetic and hostile survey logs."""
