"""The HTTP API (FastAPI): ``api.app.create_app``; ``python -m api.openapi`` writes ``openapi.yaml``."""
