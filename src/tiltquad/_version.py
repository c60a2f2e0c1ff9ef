"""The package version, in one place (read by the package root, run folders and reports)."""

__version__ = "0.1.0"
