"""Comparison studies: datasets x methods (ours and peer libraries) x initial perturbations.

``run_study(study_yaml, output_dir)`` runs a study file (a path, or the name of a bundled study:
``registration/resources/studies/<name>.yaml``) and writes its report; ``run_sequence`` does the
same for a sequence study only (odometry over a log or a folder of clouds).

Modules: ``schema`` (the study file and ``load_study``), ``engine`` (run specs, the resumable
results file, in-process / process-pool / Dask execution), ``pairs`` (the pairs study),
``sequences`` (the sequence study), ``datasets``, ``baselines``, ``perturb``, ``report``, ``record``.
"""

from __future__ import annotations

from pathlib import Path

from .engine import TIMING_COLUMNS, StudyError, safe_name
from .schema import Study, load_study

__all__ = ["TIMING_COLUMNS", "StudyError", "default_output", "load_study", "run_study", "run_sequence", "safe_name"]


def default_output(study_name: str) -> Path:
    """The default output folder of a study: ``study-results/<name>`` under the current directory.

    Not ``docs/studies/<name>``, where the committed full reports live: a quick reduced run must not
    land on them. The name is made one safe path component first (``safe_name``).

    Parameters
    ----------
    study_name : str
        The study's name (``Study.name``).

    Returns
    -------
    Path
        A relative path.
    """
    return Path("study-results") / safe_name(study_name)


def _output(study: Study, output_dir) -> Path:
    return Path(output_dir) if output_dir is not None else default_output(study.name)


def run_study(study_yaml, output_dir=None, limit: int | None = None, workers: int | None = None,
              scheduler=None, progress: bool = True):
    """Run a study (pairs or sequence), resuming from its results file, and write its report.

    Parameters
    ----------
    study_yaml : path or str
        The study file, or the name of a bundled study (``aces_2d``).
    output_dir : path, optional
        Where ``runs.jsonl``, the tables, ``summary.md`` and the plots go (default:
        ``default_output(name)``, ``study-results/<name>`` under the current directory). One study
        at a time writes a folder (a second one fails at once).
    limit : int, optional
        A reduced study: at most ``limit`` pairs per dataset and samples per level (sequence
        studies: at most ``limit`` frames per sequence). Refused into a folder that holds runs of
        the fuller study that the reduced one leaves out (its report would replace theirs).
    workers : int, optional
        Local worker processes (default: the CPU count; 1: in this process).
    scheduler : str, optional
        Address of a Dask distributed scheduler: run there (``dask.distributed.Client(address)``).
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    pandas.DataFrame
        One row per run, sorted; ``df.attrs`` holds ``executed`` (runs run by this call) and
        ``reused`` (runs found in the results file).

    Raises
    ------
    StudyError
        An invalid study file; another study writing ``output_dir``; a reduced run into a fuller
        run's folder.

    Notes
    -----
    Local workers are started with the ``spawn`` method (Open3D's OpenMP runtime is not fork-safe),
    which imports the calling script's main module in every worker: a script that calls
    ``run_study`` with more than one worker needs the usual ``if __name__ == "__main__":`` guard
    (the ``registration`` command and ``python -m registration`` have it).
    """
    study = load_study(study_yaml)
    if study.kind == "sequence":
        from .sequences import run_sequences

        return run_sequences(study, _output(study, output_dir), limit=limit, workers=workers, scheduler=scheduler,
                             progress=progress)
    from .pairs import run_pairs

    return run_pairs(study, _output(study, output_dir), limit=limit, workers=workers, scheduler=scheduler,
                     progress=progress)


def run_sequence(study_yaml, output_dir=None, limit: int | None = None, workers: int | None = None,
                 scheduler=None, progress: bool = True):
    """Run a sequence study, resuming from its results file, and write trajectories and the report.

    Parameters
    ----------
    study_yaml : path or str
        A study file with ``kind: sequence`` (or a bundled study's name).
    output_dir : path, optional
        Output folder (default ``default_output(name)``).
    limit : int, optional
        At most ``limit`` frames per sequence.
    workers, scheduler, progress
        As for ``run_study``: one task per (sequence, method).

    Returns
    -------
    pandas.DataFrame
        One row per (sequence, method), sorted, without the poses; ``attrs`` as for ``run_study``.

    Raises
    ------
    StudyError
        For a pairs study.
    """
    from .sequences import run_sequences

    study = load_study(study_yaml)
    return run_sequences(study, _output(study, output_dir), limit=limit, workers=workers, scheduler=scheduler,
                         progress=progress)
