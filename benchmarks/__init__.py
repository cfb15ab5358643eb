"""Reproduction scripts, speed scripts, tuning scripts and studies. Not installed: run from a checkout."""
