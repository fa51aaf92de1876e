"""Helpers shared by several test folders (a headless Chromium driver, ...).

Importable as ``support.<module>``: pytest puts tests/ on sys.path (its conftest.py).
"""
