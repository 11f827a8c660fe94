"""seafloor: simulation of Sirius-style dives with ground truth (terrain, survey plan, vehicle, sensors, stereo).

The entry points are light wrappers so that importing the package stays cheap:
    simulate_nav(preset_or_config, seed) -> SimulatedNav    (simulation/dive.py)
    render_pair(sim, index) -> RenderedPair                  (simulation/render.py)
    write_dive(out, preset_or_config, seed) -> Path          (simulation/dive_writer.py)
"""

import logging

logging.getLogger(__name__).addHandler(logging.NullHandler())


def simulate_nav(preset_or_config="tiny", seed: int = 0, overrides: dict | None = None):
    """Simulate terrain, plan, true motion and navigation measurements in memory (see simulation.dive)."""
    from simulation.dive import simulate_nav as _simulate_nav

    return _simulate_nav(preset_or_config, seed, overrides)


def render_pair(sim, index: int, **kwargs):
    """Render stereo pair `index` of a SimulatedNav (see simulation.render.render_pair)."""
    from simulation.render import render_pair as _render_pair

    return _render_pair(sim, index, **kwargs)


def write_dive(out, preset_or_config="tiny", seed: int = 0, overrides: dict | None = None, **kwargs):
    """Simulate and write an ACFR-layout dive folder with truth/ (see simulation.dive_writer.write_dive)."""
    from simulation.dive_writer import write_dive as _write_dive

    return _write_dive(out, preset_or_config, seed, overrides, **kwargs)
