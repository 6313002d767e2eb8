"""Mapper: object library with per-object TSDFs, Hungarian association and POCD consistency."""
