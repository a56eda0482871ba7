"""The ``shapegrasp`` command line."""
