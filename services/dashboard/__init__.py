"""Dashboard service: the whole loop live in the browser (viser scene, panels and controls)."""
