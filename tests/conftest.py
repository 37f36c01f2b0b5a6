"""Session-wide test set-up."""

import pytest

from perception.node.runtime import CACHE_ENV


@pytest.fixture(autouse=True, scope="session")
def graph_cache(tmp_path_factory):
    """The runtime's graph cache in a temporary directory, not the user's ~/.cache (child
    processes such as perception nodes inherit it)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV, str(tmp_path_factory.mktemp("graph-cache")))
        yield
