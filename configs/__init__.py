"""Processing presets (YAML overrides of the code defaults)."""
