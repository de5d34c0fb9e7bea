"""The package version (its own module, so that importing it does not import the package façade)."""

__version__ = "0.1.0"
