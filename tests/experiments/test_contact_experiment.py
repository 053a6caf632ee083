"""The contact experiment runs end to end (quick) and reports in the documented layout."""

from __future__ import annotations

import numpy as np
import pytest

from cathsense.experiments.contact import run_contact_experiment
from cathsense.experiments.report import ExperimentReport


@pytest.mark.slow
def test_contact_3d_quick(tmp_path):
    rep = run_contact_experiment("contact-3d", tmp_path, seed=0, quick=True, progress=False)
    assert isinstance(rep, ExperimentReport)
    assert rep.report_path.exists() and rep.report_path.read_text() == rep.markdown
    assert rep.figures and all(p.exists() and p.suffix == ".png" for p in rep.figures)
    s = rep.summary
    for key in ("proposed_mean_error_mm", "dic_mean_error_mm", "mean_detection_time_s",
                "false_positive_rate", "proposed_mean_error_ordered_mm", "detectors",
                "variants_mean_error_mm", "scenarios"):
        assert key in s
    assert "contact-3d-two" in s["scenarios"]
    assert "| bending | truth distal |" in rep.tables and "Fig. 6" in rep.tables
    # the accuracy floor of issue 5 on the (quick) simulated experiment
    assert s["proposed_mean_error_mm"] <= 0.03 * s["sensed_length_mm"]
    assert s["proposed_mean_error_mm"] < s["dic_mean_error_mm"]
    assert np.isfinite(s["mean_detection_time_s"]) and s["mean_detection_time_s"] <= 0.5
    assert s["false_positive_rate"] <= 0.01


def test_unknown_experiment(tmp_path):
    with pytest.raises(ValueError, match="expected an experiment"):
        run_contact_experiment("contact-4d", tmp_path)
