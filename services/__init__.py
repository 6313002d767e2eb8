"""semnav services: one folder per process, each a pure core plus a thin bus shell."""
