"""cathsense.plot"""

from cathsense.plot import shape  # noqa: F401  [C] shape experiment figures

from . import contact  # noqa: F401  [D] contact experiment figures
