"""Seeded scene generation (a foundation: pure functions, no bus, no service imports).

``generate_scene(family, seed, index)`` draws one scenario of a family, checks it solvable
on a grid and redraws it deterministically when it is not; ``write_scenes`` writes the
TOML files ``semnav scenes`` produces. See :mod:`services.scenes.families`.
"""
