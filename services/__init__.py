"""MonteScan domain layer: engine, pipelines, I/O, evaluation, simulators. No web code."""
