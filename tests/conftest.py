"""Suite-wide test settings.

Hypothesis: no per-example deadline (timings are never asserted in tests; a loaded 2-core CI
machine must not turn a slow example into a failure). Under CI (``CI=true``) the examples are
derandomized, so a run is reproducible; locally they are random, which finds more.
"""

import os

from hypothesis import settings

settings.register_profile("cathsense", deadline=None, print_blob=True)
settings.register_profile("cathsense-ci", deadline=None, print_blob=True, derandomize=True)
settings.load_profile("cathsense-ci" if os.environ.get("CI") == "true" else "cathsense")
