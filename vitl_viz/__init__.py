"""vitl's user-facing layer: the ``vitl`` command line (and, next, the viser viewer)."""
