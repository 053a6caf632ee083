"""Multi-contact detection and localization from FBG curvature (contact-localization paper).

Free-space kNN curvature models (:mod:`.models`), detection by E_k / e_k (:mod:`.detection`),
distal contact and actuation curvature (:mod:`.localization`), optimal piecewise-linear
segmentation (:mod:`.segmentation`), the DiC baseline (:mod:`.dic`), the batch framework
(:mod:`.pipeline`) and a streaming wrapper (:mod:`.streaming`). See docs/contact.md.
"""

from cathsense.contact.detection import (
    calibrate_threshold,
    error_matrix,
    free_space_errors,
    mean_error,
    smooth_causal,
)
from cathsense.contact.dic import dic_contacts
from cathsense.contact.localization import (
    actuation_curvature,
    distal_contact_cost,
    locate_distal_contact,
    two_piece_errors,
)
from cathsense.contact.models import (
    Coverage,
    FreeSpaceModel,
    TrainingCoverageWarning,
    train_free_space_model,
    training_coverage,
)
from cathsense.contact.pipeline import (
    METHODS,
    ContactBatch,
    ContactEstimate,
    ContactSettings,
    calibrate_model,
    localize_contacts,
)
from cathsense.contact.segmentation import (
    Segmentation,
    brute_force_segmentation,
    segment_profiles,
)
from cathsense.contact.streaming import ContactLocalizer

__all__ = [
    "METHODS",
    "ContactBatch",
    "ContactEstimate",
    "ContactLocalizer",
    "ContactSettings",
    "Coverage",
    "FreeSpaceModel",
    "Segmentation",
    "TrainingCoverageWarning",
    "actuation_curvature",
    "brute_force_segmentation",
    "calibrate_model",
    "calibrate_threshold",
    "dic_contacts",
    "distal_contact_cost",
    "error_matrix",
    "free_space_errors",
    "locate_distal_contact",
    "localize_contacts",
    "mean_error",
    "segment_profiles",
    "smooth_causal",
    "train_free_space_model",
    "training_coverage",
    "two_piece_errors",
]
