"""Point-cloud format readers: each opens a file as a RawSource of chunks (see base.py)."""
