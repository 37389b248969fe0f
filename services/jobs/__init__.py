"""Job store and execution: models and store (``store``), upload checks (``inputs``), job kinds and
their pipelines (``registry``, ``runners``), one attempt of a job (``execute``), webhooks (``webhooks``)."""
