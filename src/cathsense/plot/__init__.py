"""cathsense.plot"""

from cathsense.plot import shape  # noqa: F401  [C] shape experiment figures
