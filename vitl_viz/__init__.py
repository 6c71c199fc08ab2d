"""vitl's user-facing layer: the ``vitl`` command line (:mod:`vitl_viz.cli`) and the viser viewer (:mod:`vitl_viz.app`)."""
