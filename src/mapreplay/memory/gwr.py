"""Placeholder until the map lands (being written now)."""
class GWRReplay:  # noqa
    def __init__(self, *a, **k):
        raise NotImplementedError("GWRReplay is being written")
