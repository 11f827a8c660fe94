"""seafloor: the ground floor under the algorithm packages.

Errors, atomic writes, the dive's local frame and CRS conversions, dataclass-YAML, the dive spec, the data types that
files hold (poses, trajectories, sensor samples, cameras) and every reader and writer of a file format (`formats/`).
It imports no other package of seafloor (tests/test_architecture.py keeps it so).
"""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())
