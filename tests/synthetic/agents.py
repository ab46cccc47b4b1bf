"""Agent classes for the tests of ``dkcf ... --agent`` and variants files: importable by
sweep worker processes (``tests/`` is on their ``sys.path``), so named
``synthetic.agents:<class>``."""

from __future__ import annotations

from trackers import TrackSet
from trackers.perception.agent import LocalAgent


class SilentLocalAgent(LocalAgent):
    """A :class:`LocalAgent` whose global view is empty: an agent of its own that a test can
    tell from the built-in one (its global rows see no object)."""

    def global_tracks(self) -> TrackSet:
        tracks = self.local_tracks()
        return TrackSet(tracks.ids[:0], tracks.x[:0], tracks.P[:0])
