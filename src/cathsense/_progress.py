"""Progress bars for long work, in one place.

A bar is shown on stderr only when asked for and when stderr is a terminal, so logs, CI output
and redirected files never fill with carriage-return updates.
"""

from __future__ import annotations

import sys

from tqdm import tqdm


def progress_bar(iterable=None, *, enabled: bool = True, **kwargs) -> tqdm:
    """A tqdm bar on stderr; ``enabled=False`` hides it, and it hides itself off a terminal.

    Keyword arguments go to :class:`tqdm.tqdm` (``total``, ``desc``, ``unit``, ``leave`` ...).
    """
    kwargs.setdefault("file", sys.stderr)
    # tqdm's disable=None means "disable when the output is not a TTY".
    return tqdm(iterable, disable=None if enabled else True, **kwargs)


#: Print a line without breaking an active bar (``tqdm.write``).
progress_bar.write = tqdm.write
