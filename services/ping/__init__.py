"""A bus echo responder for round-trip measurements (``python -m services.ping``)."""
