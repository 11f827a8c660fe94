"""seafloor: stereo."""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())
