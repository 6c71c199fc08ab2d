"""vitl's engine: sets, plants, controllers, reachability, metrics and learning.

The engine never imports the viewer; everything it returns is plain data.
"""
