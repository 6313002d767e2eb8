"""Repository root on sys.path, so tests import ``schemas`` and ``services`` directly."""
