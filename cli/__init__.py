"""The ``montescan`` command line: every pipeline without a server."""
