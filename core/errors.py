"""Exceptions of seafloor. Raised at the edges (readers, config, dive layout); `cli.py` turns them into one line."""


class SeafloorError(Exception):
    """Base of every error that a user can fix by changing their input."""


class ConfigError(SeafloorError):
    """A config file or `--set` override is wrong (unknown key, bad type)."""


class DiveLayoutError(SeafloorError):
    """The dive folder or its dive.yaml is missing something or names something that is not there."""


class SensorDataError(SeafloorError):
    """A raw sensor log is unreadable (too many bad lines, missing file, impossible values)."""


class CalibrationError(SeafloorError):
    """A calibration file has the wrong number count or an impossible matrix."""


class StageError(SeafloorError):
    """A stage cannot run because an input product is missing."""
