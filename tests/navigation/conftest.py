import numpy as np
import pytest


@pytest.fixture(scope="session")
def demo_sim():
    """The simulator's demo dive (navigation only, in memory, ~0.5 s)."""
    import simulation

    return simulation.simulate_nav("demo", seed=0)


@pytest.fixture(scope="session")
def demo_closures(demo_sim):
    """150 synthetic loop closures on the demo dive, 10 % of them wrong."""
    from navigation.synthetic import synthetic_loop_closures

    return synthetic_loop_closures(demo_sim.truth_cam, 150, np.random.default_rng(1))
