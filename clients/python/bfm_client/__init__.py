"""Python client for the humanoid BFM inference service."""
