"""The shared foundation: what several services need, owned by none of them.

Planar poses (:mod:`se2`), the pinhole camera (:mod:`camera`), sampling a grid field
(:mod:`grid_field`), box geometry (:mod:`boxes`), scenario and stack files
(:mod:`scenario`, :mod:`stack`), the registry of services (:mod:`registry`) and array
type aliases (:mod:`arrays`). A service may import this package, ``schemas``,
``services.bus`` and ``services.runtime``, never another service
(docs/architecture.md, "The rule"; ``tests/test_import_rule.py``).
"""
