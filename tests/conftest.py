import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    # The suite's nets are tiny: one thread is faster than two, and immune to a busy machine.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# The extension toys register themselves on import: tests/test_registries.py imports each
# for one test and then takes its registration back (doctest collection would import them
# for the whole session).
collect_ignore = ["extensions"]
