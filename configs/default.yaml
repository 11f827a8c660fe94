# The default processing settings: the code defaults, unchanged. Copy a section into <dive>/config.yaml to override.
{}
