"""Which topics a recording or a conversion takes, with ``ros2 bag record``'s selection options.

A topic is taken when it is named (``topics``), matches ``regex``, or ``all_topics`` is set; then it is dropped
if it is in ``exclude_topics`` or matches ``exclude_regex``. As in rosbag2, the regexes match the whole name
(``re.fullmatch``, std::regex_match), and ``--all`` leaves out /rosout and /parameter_events unless named.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable

#: Topics every ROS 2 process publishes; ``--all`` leaves them out unless listed with ``--topics``.
HIDDEN_BY_DEFAULT = ("/rosout", "/parameter_events")


class SelectionError(ValueError):
    """A selection that cannot work (a bad regex, nothing asked for)."""


@dataclasses.dataclass(frozen=True)
class TopicFilter:
    topics: frozenset[str] = frozenset()
    regex: str = ""
    exclude_topics: frozenset[str] = frozenset()
    exclude_regex: str = ""
    all_topics: bool = False

    @classmethod
    def build(
        cls,
        topics: Iterable[str] = (),
        regex: str = "",
        exclude_topics: Iterable[str] = (),
        exclude_regex: str = "",
        all_topics: bool = False,
    ) -> TopicFilter:
        for name, pattern in (("regex", regex), ("exclude-regex", exclude_regex)):
            try:
                re.compile(pattern)
            except re.error as exc:
                raise SelectionError(f"--{name} {pattern!r} is not a valid regular expression: {exc}") from None
        return cls(frozenset(topics), regex, frozenset(exclude_topics), exclude_regex, all_topics)

    @property
    def empty(self) -> bool:
        """Nothing is asked for (no topics, no regex, not all)."""
        return not (self.topics or self.regex or self.all_topics)

    def __call__(self, topic: str) -> bool:
        if topic in self.exclude_topics or (self.exclude_regex and re.fullmatch(self.exclude_regex, topic)):
            return False
        if topic in self.topics or (self.regex and re.fullmatch(self.regex, topic)):
            return True
        return self.all_topics and topic not in HIDDEN_BY_DEFAULT
