"""Sub-commands of the ``shakelab`` command line, one module each."""
