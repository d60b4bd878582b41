"""Data stages of the pipeline (simulate, ingest, identify, conform-check) live here."""
