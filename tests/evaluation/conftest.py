from tests.support.threads import one_torch_thread  # noqa: F401 (autouse fixture for every evaluation test)
