"""The ``headway`` command line (:mod:`headway.cli.app`); the top layer, which may import every
other (docs/architecture.md)."""
