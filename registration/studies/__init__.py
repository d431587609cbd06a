"""Comparison studies: datasets x methods (ours and peer libraries) x initial perturbations.

``run_study(study_yaml, output_dir)`` runs a study file (``studies/*.yaml``) and writes its report;
``run_sequence`` does the same for a sequence study (odometry over a log or a folder of clouds).
See ``registration.studies.harness`` for the file format.
"""

from .harness import TIMING_COLUMNS, StudyError, load_study, run_study
from .sequences import run_sequence

__all__ = ["TIMING_COLUMNS", "StudyError", "load_study", "run_study", "run_sequence"]
