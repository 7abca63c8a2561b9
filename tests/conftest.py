import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def scenario2_records(tmp_path_factory):
    """Imported scenario-2 recordings for the scenario-2 study tests (110 intersection
    recordings written as a records file), and a study cache beside them, shared by
    those tests: the first study run trains its 1-epoch LSTM there and the next reads
    it back (the same file, split and seed name the same checkpoint). Each test used to
    simulate and train its own, the same bytes twice."""
    from cpjax.data.recorded import records_from_trajectories, write_records
    from cpjax.sim.intersection import IntersectionConfig, generate_intersection

    d = tmp_path_factory.mktemp("scenario2_records")
    raw, _ = generate_intersection(
        110, seed=5, cfg=IntersectionConfig(duration=12.0, history=5.0), batch=128
    )
    return write_records(d / "rec.npz", records_from_trajectories(raw)), d / "cache"
