"""Object-aware control barrier function service: object library in, CBF grid out."""
