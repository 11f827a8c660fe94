"""Camera-only mosaics: a seabed mosaic from images alone (no navigation needed)."""
