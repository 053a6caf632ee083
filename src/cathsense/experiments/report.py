"""The result of one reproduced experiment, shared by the shape and contact experiments.

Every ``run_*_experiment`` function returns an :class:`ExperimentReport`; the CLI
(``cathsense experiment NAME``) prints :attr:`ExperimentReport.tables` and the path of the
Markdown report, and tests read :attr:`ExperimentReport.summary`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class ExperimentReport:
    """What an experiment produced.

    Attributes
    ----------
    markdown : str
        The full Markdown report (also written to :attr:`report_path`), tables and figure links.
    tables : str
        The result tables as plain text for the terminal.
    figures : tuple of Path
        PNG figures written by the experiment (inside its output directory).
    report_path : Path
        Where the Markdown report was written.
    summary : dict
        Headline numbers by name (plain floats, ints, strings, bools or nested dicts of them),
        e.g. ``{"proposed_mean_error_mm": 4.2, "dic_mean_error_mm": 15.0}``; documented by each
        experiment.
    """

    markdown: str
    tables: str
    figures: tuple[Path, ...]
    report_path: Path
    summary: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "figures", tuple(Path(p) for p in self.figures))
        object.__setattr__(self, "report_path", Path(self.report_path))
