"""The Celery app and its thin tasks (``celery -A workers.app worker`` or ``montescan worker``)."""
